"""Errors a user can act on: each message says what was wrong, where, and what to do."""


class A2SError(Exception):
    """An error the command line reports as one clear message (no traceback)."""


class CaptureError(A2SError):
    """A capture cannot be read as a whole (unknown layout, missing intrinsics, count mismatch)."""


class BadFrameError(A2SError):
    """One frame's file is unreadable or truncated; ingest skips it and records why."""

    def __init__(self, file: str, reason: str):
        super().__init__(f"{file}: {reason}")
        self.file = file
        self.reason = reason


class WorkspaceLockedError(A2SError):
    """Another process is writing to the workspace."""


class ConfigError(A2SError):
    """A config file or override is invalid (unknown key, wrong type)."""
