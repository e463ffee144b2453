"""Camera model (pinhole + distortion) and rigid transforms; the bottom layer."""
