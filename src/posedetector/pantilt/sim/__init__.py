"""Simulated pan-tilt boards (device model, pyserial's sim:// URL, a pty) and a camera riding one."""
