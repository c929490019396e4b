"""The depth camera interface used by the rig control layer."""

from __future__ import annotations

from dataclasses import dataclass
from types import TracebackType
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from recordings.types import CameraIntrinsics


@dataclass(frozen=True)
class DepthFrame:
    """One capture from the camera, ready for the recording format."""

    depth: NDArray[np.uint16]  # (H, W) raw z16 frame
    intrinsics: CameraIntrinsics
    points_m: NDArray[np.float32]  # (N, 3) camera frame, cropped to the object box
    stamp_ns: int


class DepthCamera(Protocol):
    def connect(self) -> None: ...
    def capture(self) -> DepthFrame: ...
    def close(self) -> None: ...
    def __enter__(self) -> DepthCamera: ...
    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...
