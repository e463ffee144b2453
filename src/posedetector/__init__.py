"""PoseDetector: 6-DoF pose of square fiducial markers (ArUco / AprilTag) from a camera.

The core (everything outside ``posedetector.tui``) never imports Textual, so the CLI,
tests and benchmarks can use it on a headless machine.
"""

__version__ = "0.1.0"
