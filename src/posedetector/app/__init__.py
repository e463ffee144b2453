"""The app layer, shared by the CLI and the TUI: sessions, recording, status (no Textual)."""
