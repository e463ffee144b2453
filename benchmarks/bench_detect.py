"""Detect+pose speed and accuracy beside plain OpenCV (the same as `make bench`)."""

from posedetector.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["bench", *__import__("sys").argv[1:]]))
