"""Marker dictionaries, the detector and corner refinements."""
