"""How the daemon's long-running commands (``run``, ``serve``) end on an error.

Exit codes (README, "Exit codes"): 2 for a configuration problem, which restarting will
not mend (a bad value, a device that is not there at all); 1 for a run-time failure a
supervisor may retry. :func:`exit_codes` maps the package's errors onto them.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from daemon.errors import ConfigError, DaemonError
from recordings.cliutil import EXIT_BAD_INPUT, BadInput, cli_errors

EXIT_CONFIG = EXIT_BAD_INPUT  # 2: restarting will not help


class ConfigClickError(BadInput):
    """A configuration problem (exit code 2: restarting will not help)."""


def device_absent(exc: BaseException) -> bool:
    """Whether ``exc`` (or what it wraps) says a device is not there at all: the serial
    port does not exist or no camera is found. A configuration-class failure (exit 2):
    a supervisor restarting the daemon would fail the same way forever."""
    from daemon.camera.errors import CameraNotFoundError
    from daemon.motors.errors import SerialPortNotFoundError

    seen: set[int] = set()
    cur: BaseException | None = exc
    while cur is not None and id(cur) not in seen:
        if isinstance(cur, (CameraNotFoundError, SerialPortNotFoundError)):
            return True
        seen.add(id(cur))
        cur = cur.__cause__ if cur.__cause__ is not None else cur.__context__
    return False


def is_config_problem(exc: BaseException) -> bool:
    """Exit 2: a bad configuration value, or a device that is not there at all."""
    return isinstance(exc, ConfigError) or device_absent(exc)


@contextlib.contextmanager
def exit_codes() -> Iterator[None]:
    """Turn the daemon's and the recordings' errors into click exceptions with the exit
    code they deserve (:func:`recordings.cliutil.cli_errors`, the CLIs' one wrapper; a
    click exception passes through; an OS error, e.g. a read-only session directory met
    by the resume repair, is a run-time failure naming the path)."""
    from recordings.errors import RecordingError

    with cli_errors((DaemonError, RecordingError), is_config_problem):
        yield
