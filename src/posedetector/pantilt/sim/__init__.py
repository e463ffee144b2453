"""Simulated pan-tilt boards: the device model, pyserial's sim:// URL and a pty."""
