"""How the daemon's long-running commands (``run``, ``serve``) end on an error.

Exit codes (README, "Exit codes"): 2 for a configuration problem, which restarting will
not mend (a bad value, a device that is not there at all); 1 for a run-time failure a
supervisor may retry. :func:`exit_codes` maps the package's errors onto them.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import click

from daemon.errors import ConfigError, DaemonError

EXIT_CONFIG = 2


class ConfigClickError(click.ClickException):
    """A configuration problem (exit code 2: restarting will not help)."""

    exit_code = EXIT_CONFIG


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


@contextlib.contextmanager
def exit_codes() -> Iterator[None]:
    """Turn the daemon's and the recordings' errors into click exceptions with the exit
    code they deserve (a click exception passes through)."""
    from recordings.errors import RecordingError

    try:
        yield
    except click.ClickException:
        raise
    except ConfigError as exc:
        raise ConfigClickError(str(exc)) from exc
    except (DaemonError, RecordingError) as exc:
        if device_absent(exc):
            raise ConfigClickError(str(exc)) from exc
        raise click.ClickException(str(exc)) from exc
    except OSError as exc:  # e.g. a read-only session directory met by the resume repair
        where = f" ({exc.filename})" if exc.filename else ""
        raise click.ClickException(f"file system error{where}: {exc.strerror or exc}") \
            from exc
