"""Where the captures of a session go: the writer protocol and the MCAP writer."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Protocol

from daemon.session.config import SessionConfig
from recordings.types import Capture, SessionMeta


class CaptureWriter(Protocol):
    def write_capture(self, capture: Capture) -> None: ...
    def close(self) -> None: ...


WriterFactory = Callable[[Path, SessionMeta, SessionConfig], CaptureWriter]


def default_writer_factory(
    session_dir: Path, meta: SessionMeta, cfg: SessionConfig
) -> CaptureWriter:
    from recordings.writer import SessionWriter

    return SessionWriter(
        session_dir,
        meta,
        captures_per_segment=cfg.captures_per_segment,
        fsync=cfg.fsync,
        compression=cfg.compression,
        attachments=dict(cfg.attachments) or None,
    )
