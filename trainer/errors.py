"""Exceptions of the trainer package: one root, typed children."""


class TrainerError(Exception):
    """Root of every error raised by :mod:`trainer`."""


class ConfigError(TrainerError):
    """A stage configuration is invalid (the message names the field and the value)."""


class DataError(TrainerError):
    """Input data (recordings, view store, hash table) is missing or inconsistent."""
