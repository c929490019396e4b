"""Next-best-view prediction from a trained checkpoint (CLI and the daemon's closed loop).

>>> p = NbvPredictor.load(Path("model.pt"))
>>> nbv = p.predict(points_m, yaw_ticks=2048, pitch_ticks=2048, top_k=5)
>>> nbv.best.yaw_ticks, nbv.best.pitch_ticks

The initial view's Betti numbers are computed on the fly with the topology engine
(``trainer.topology.compute_betti``) at the radii the model was trained with, from the
cloud prepared as the hash table's views were: moved into the object frame with the
kinematic transform of its pose (Betti numbers are rigid-invariant, but the view
filter's voxel grid is anchored in the object frame) and voxel-filtered like them
(``trainer.tur.union.voxel_filter`` at the table's voxel size, saved in the checkpoint).
The table's views were also refined by ICP, which a single new view cannot be.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from recordings.rig import RigGeometry, transform_points
from trainer.errors import ConfigError, DataError
from trainer.policy.dataset import encode

if TYPE_CHECKING:  # torch is imported when a network is loaded, not for the records here
    from trainer.policy.checkpoint import Checkpoint


class BettiLike(Protocol):
    """What the topology engine returns (``trainer.topology.BettiNumbers``)."""

    @property
    def beta0(self) -> Sequence[int]: ...

    @property
    def beta1(self) -> Sequence[int]: ...


BettiFn = Callable[[NDArray[np.float64], tuple[float, ...]], BettiLike]
Frame = Literal["camera", "object"]


def _default_betti_fn(points_m: NDArray[np.float64], radii_m: tuple[float, ...]) -> BettiLike:
    from trainer.topology import compute_betti

    result: BettiLike = compute_betti(points_m, radii_m)
    return result


@dataclass(frozen=True)
class ActionChoice:
    """One candidate next view: its bucket, centre angles and motor ticks."""

    action: int
    yaw_bucket: int
    pitch_bucket: int
    yaw_deg: float  # axis angle of the bucket centre
    pitch_deg: float
    yaw_ticks: int  # motor ticks of the bucket centre
    pitch_ticks: int
    # the paper network: predicted reward V(initial U view) - V(initial); the tree
    # policy: its score (per-state standardised, only the ranking means something)
    predicted_value: float


#: What :attr:`ActionChoice.predicted_value` is.
ValueKind = Literal["reward", "score"]


@dataclass(frozen=True)
class NbvPrediction:
    """The ranked next views (best first) for one initial view."""

    ranked: tuple[ActionChoice, ...]
    initial_action: int
    initial_yaw_ticks: float
    initial_pitch_ticks: float
    radii_m: tuple[float, ...]
    beta0: tuple[int, ...]
    beta1: tuple[int, ...]
    n_points: int
    value_kind: ValueKind = "reward"
    model: str = ""  # the model file used

    @property
    def best(self) -> ActionChoice:
        return self.ranked[0]

    @property
    def alternatives(self) -> tuple[ActionChoice, ...]:
        return self.ranked[1:]

    def to_json(self) -> str:
        d = asdict(self)
        d["best"] = asdict(self.best)
        return json.dumps(d, indent=1)


def prepare_view(
    points_m: NDArray[np.floating[Any]],
    yaw_ticks: float,
    pitch_ticks: float,
    *,
    rig: RigGeometry,
    voxel_m: float | None,
    frame: Frame = "camera",
) -> NDArray[np.float64]:
    """A single view as the views of the tables were prepared: moved into the object
    frame with the kinematic transform of ``rig`` at this pose (``frame="camera"``) and
    voxel-filtered at ``voxel_m`` (grid anchored in the object frame; None: no filter)."""
    pts = np.asarray(points_m, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise DataError(f"points_m must be (N, 3), got shape {pts.shape}")
    if not np.isfinite(pts).all():
        raise DataError("points_m has non-finite coordinates")
    if frame == "camera":
        pts = transform_points(rig.object_from_camera(yaw_ticks, pitch_ticks), pts)
    elif frame != "object":
        raise ConfigError(f"frame must be 'camera' or 'object', got {frame!r}")
    if voxel_m is not None and pts.shape[0] > 0:
        from trainer.tur.union import voxel_filter

        pts = voxel_filter(pts, voxel_m).astype(np.float64)
    return pts


def choice_of(grid: Any, action: int, value: float) -> ActionChoice:
    """The :class:`ActionChoice` of ``action`` on ``grid`` (an ActionGrid)."""
    yi, pj = grid.split(action)
    yaw, pitch = grid.centre_angles_rad(action)
    yt, pt = grid.centre_ticks(action)
    return ActionChoice(action, yi, pj, math.degrees(yaw), math.degrees(pitch), yt, pt, value)


class NbvPredictor:
    """A loaded policy that maps an initial view to its next best views."""

    def __init__(self, checkpoint: Checkpoint, betti_fn: BettiFn | None = None) -> None:
        self.checkpoint = checkpoint
        self.config = checkpoint.config
        self.grid = checkpoint.config.grid
        self.net = checkpoint.build_network()
        self._betti_fn = betti_fn or _default_betti_fn
        self.path: Path | None = None  # the checkpoint file, when loaded from one

    @classmethod
    def load(cls, path: Path, betti_fn: BettiFn | None = None) -> NbvPredictor:
        from trainer.policy.checkpoint import Checkpoint

        p = cls(Checkpoint.load(path), betti_fn)
        p.path = Path(path)
        return p

    @property
    def radii_m(self) -> tuple[float, ...]:
        return self.checkpoint.radii_m

    # ------------------------------------------------------------------ API
    def prepare_cloud(
        self,
        points_m: NDArray[np.floating[Any]],
        yaw_ticks: float,
        pitch_ticks: float,
        *,
        frame: Frame = "camera",
        rig: RigGeometry | None = None,
    ) -> NDArray[np.float64]:
        """The initial view as the table's views were prepared: object frame (kinematic
        transform of ``rig``, default the model's, at this pose) and voxel filter
        (:func:`prepare_view`)."""
        return prepare_view(points_m, yaw_ticks, pitch_ticks, rig=rig or self.grid.rig,
                            voxel_m=self.checkpoint.view_voxel_m, frame=frame)

    def predict(
        self,
        points_m: NDArray[np.floating[Any]],
        yaw_ticks: float,
        pitch_ticks: float,
        top_k: int = 5,
        *,
        frame: Frame = "camera",
        rig: RigGeometry | None = None,
        allowed: NDArray[np.bool_] | None = None,
    ) -> NbvPrediction:
        """NBV of the initial view ``points_m`` (N, 3, metres, in ``frame``) seen at this
        pose; ``allowed`` (A,) restricts the candidate actions."""
        pts = self.prepare_cloud(points_m, yaw_ticks, pitch_ticks, frame=frame, rig=rig)
        b = self._betti_fn(pts, self.radii_m)
        return self.predict_from_betti(
            b.beta0, b.beta1, yaw_ticks, pitch_ticks, top_k, allowed=allowed,
            n_points=pts.shape[0],
        )

    def values(self, beta0: Sequence[int], beta1: Sequence[int], yaw_ticks: float,
               pitch_ticks: float) -> NDArray[np.float64]:
        """(A,) predicted reward of every action, in reward units.

        The pose inputs are the centre angles of the bucket the initial view falls in
        (``grid.centre_angles_rad``), not the read-back angles: the network was trained on
        table states whose pose is their bucket's centre
        (:func:`trainer.policy.dataset.encode_states`), so two poses in one bucket with
        the same Betti numbers get the same prediction.
        """
        initial = self.grid.bucket_of(yaw_ticks, pitch_ticks)
        if initial is None:
            ax = self.grid.pitch_axis
            raise ConfigError(
                f"pitch {pitch_ticks} ticks is outside the pitch limits "
                f"{ax.min_ticks}..{ax.max_ticks}"
            )
        R = len(self.radii_m)
        if len(beta0) != R or len(beta1) != R:
            raise DataError(
                f"need Betti numbers at {R} radii {self.radii_m}, got {len(beta0)} and "
                f"{len(beta1)}"
            )
        betti = np.stack([np.asarray(beta0, float), np.asarray(beta1, float)], axis=-1)[None]
        yaw_c, pitch_c = self.grid.centre_angles_rad(initial)
        yaw = np.array([yaw_c], dtype=np.float64)
        pitch = np.array([pitch_c], dtype=np.float64)
        x = encode(betti, yaw, pitch, grid=self.grid, cfg=self.config.observation,
                   norm=self.checkpoint.normalisation)
        import torch

        with torch.inference_mode():
            v = self.net(torch.from_numpy(x))[0].numpy().astype(np.float64)
        return np.asarray(v * self.checkpoint.normalisation.reward_scale)

    def predict_from_betti(
        self,
        beta0: Sequence[int],
        beta1: Sequence[int],
        yaw_ticks: float,
        pitch_ticks: float,
        top_k: int = 5,
        *,
        allowed: NDArray[np.bool_] | None = None,
        n_points: int = 0,
    ) -> NbvPrediction:
        """As :meth:`predict`, from the initial view's Betti numbers."""
        if top_k < 1:
            raise ConfigError(f"top_k must be >= 1, got {top_k}")
        initial = self.grid.bucket_of(yaw_ticks, pitch_ticks)
        if initial is None:
            ax = self.grid.pitch_axis
            raise ConfigError(
                f"pitch {pitch_ticks} ticks is outside the pitch limits "
                f"{ax.min_ticks}..{ax.max_ticks}"
            )
        v = self.values(beta0, beta1, yaw_ticks, pitch_ticks)
        mask = np.ones(v.shape[0], dtype=bool) if allowed is None else np.asarray(allowed, bool)
        if mask.shape != v.shape:
            raise ConfigError(f"allowed must have shape {v.shape}, got {mask.shape}")
        if not self.config.allow_same_view:
            mask = mask.copy()
            mask[initial] = False
        if not mask.any():
            raise ConfigError("no allowed action to choose from")
        import torch

        from trainer.policy.network import masked_topk

        vals, idx = masked_topk(torch.from_numpy(v), torch.from_numpy(mask), top_k)
        ranked = tuple(
            self.choice(int(a), float(val))
            for a, val in zip(idx.tolist(), vals.tolist(), strict=True)
            if math.isfinite(val)
        )
        return NbvPrediction(
            ranked=ranked,
            initial_action=initial,
            initial_yaw_ticks=float(yaw_ticks),
            initial_pitch_ticks=float(pitch_ticks),
            radii_m=self.radii_m,
            beta0=tuple(int(b) for b in beta0),
            beta1=tuple(int(b) for b in beta1),
            n_points=int(n_points),
            model="" if self.path is None else str(self.path),
        )

    def choice(self, action: int, value: float) -> ActionChoice:
        return choice_of(self.grid, action, value)


# --------------------------------------------------------------------------- inputs
@dataclass(frozen=True)
class CaptureInput:
    """The initial view taken from a recording."""

    points_m: NDArray[np.float32]  # camera frame, as recorded (Betti numbers are rigid-invariant)
    yaw_ticks: int  # read back after the move
    pitch_ticks: int
    object_name: str
    rig: RigGeometry  # the session's rig geometry


def read_capture(path: Path, index: int) -> CaptureInput:
    """Capture ``index`` of a recording (a session directory or one segment file)."""
    from recordings.reader import open_session

    session = open_session(path)
    for cap in session.captures():
        if cap.index == index:
            if not cap.ok:
                raise DataError(f"{path}: capture {index} failed ({cap.failure_reason})")
            if cap.points_m.shape[0] == 0:
                raise DataError(f"{path}: capture {index} has no points")
            return CaptureInput(
                cap.points_m, cap.yaw_ticks, cap.pitch_ticks, cap.object_name, session.meta.rig
            )
    raise DataError(f"{path}: no complete capture with index {index}")
