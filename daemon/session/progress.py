"""The progress bar of ``--progress`` (tqdm, imported only when it is shown), and the
logging redirected around it."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from typing import Any

from daemon.session.config import SessionConfig


def progress_bar(cfg: SessionConfig, initial: int) -> Any:
    if not cfg.progress:
        return None
    from tqdm import tqdm

    return tqdm(total=cfg.poses, initial=initial, unit="pose", desc=cfg.object_name,
                dynamic_ncols=True, file=sys.stderr, smoothing=0.05)


@contextlib.contextmanager
def redirect_logging(enabled: bool) -> Iterator[None]:
    if not enabled:
        yield
        return
    from tqdm.contrib.logging import logging_redirect_tqdm

    with logging_redirect_tqdm():
        yield
