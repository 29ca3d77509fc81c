"""The review console (`raiden web`): browse episodes, look at their frames, depth, joints and
checks, and review them. Sits on top like the CLI: it imports db, storage and settings."""

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
