"""The operator's Textual app (``posedetector``, ``posedetector tui``, ``posedetector demo``).

The only package that imports Textual; ``app.make_app`` builds the app. See docs/tui.md.
"""
