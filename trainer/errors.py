"""Exceptions of the trainer package: one root, typed children."""

from __future__ import annotations

from pathlib import Path


class TrainerError(Exception):
    """Root of every error raised by :mod:`trainer`."""


class ConfigError(TrainerError):
    """A stage configuration is invalid (the message names the field and the value)."""


class DataError(TrainerError):
    """Input data (recordings, view store, hash table) is missing or inconsistent."""


class CloudFileError(DataError):
    """A cloud file cannot be used: unreadable, truncated, empty, non-finite or absurd."""

    def __init__(self, path: Path, message: str) -> None:
        super().__init__(message)
        self.path = Path(path)


class HashDbError(DataError):
    """A hash table file is not one (another application's SQLite file, or corrupted)."""

    def __init__(self, path: Path, message: str) -> None:
        super().__init__(message)
        self.path = Path(path)


class StoreError(DataError):
    """The view store cannot be created or written (e.g. an unwritable directory)."""

    def __init__(self, path: Path, message: str) -> None:
        super().__init__(message)
        self.path = Path(path)
