"""Poses from corners: the single-marker solve, objects of several markers, filters."""
