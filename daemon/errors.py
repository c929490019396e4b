"""Exceptions of the daemon package: one root, typed children per device."""


class DaemonError(Exception):
    """Root of every error raised by :mod:`daemon`."""


class ConfigError(DaemonError):
    """A firmware/camera configuration file is invalid (message names file, key, range)."""


class MotorError(DaemonError):
    """Root of motor bus errors."""


class CameraError(DaemonError):
    """Root of camera errors."""
