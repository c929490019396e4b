"""Single-step NBV methods of the benchmark, as scores over (state, action).

A method is fitted on training states and scores every action of every state of a
:class:`~trainer.policy.dataset.StateSet` (higher is better; its choice is the allowed
action of highest score). States are (object, initial bucket) pairs; the objects'
:class:`~trainer.benchmark.data.BenchObject` give the views the features come from.

* :class:`LookupMethod`: the mean training reward of (initial bucket, action), the
  action's mean where the bucket has no training state (pose only).
* :class:`BestFixedMethod`: the action of highest mean training reward, always.
* :class:`FeaturePolicy`: gradient-boosted trees on (state, action) features: the
  lookup of per-state standardised rewards as a prior, the relative pose, and the
  observation (:mod:`trainer.benchmark.features`). Trained on per-state standardised
  rewards (``target="z"``: only the ranking within a state matters for the choice) or
  on rewards minus the state's mean (``"centred"``: states weigh by their spread, as in
  the normalised score). Its lookup feature
  for a training state leaves that state's object out, so that the trees learn how far
  the prior transfers to an unseen object.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from trainer.actions import ActionGrid
from trainer.benchmark.data import BenchObject
from trainer.benchmark.features import DIRECTIONAL_NAMES, CloudFeatures
from trainer.errors import ConfigError
from trainer.policy.dataset import StateSet
from trainer.policy.geometry import angle_matrix_deg

FeatureSet = Literal["pose", "view", "view_only"]
Weighting = Literal["none", "spread"]
Target = Literal["z", "centred"]


def standardised_rewards(states: StateSet) -> NDArray[np.float64]:
    """(N, A) rewards standardised per state over its allowed actions (NaN masked)."""
    r = np.where(states.mask, states.rewards, np.nan)
    mu = np.nanmean(r, axis=1, keepdims=True)
    sd = np.nanstd(r, axis=1, keepdims=True)
    return np.asarray((r - mu) / np.where(sd > 1e-9, sd, 1.0))


def centred_rewards(states: StateSet) -> NDArray[np.float64]:
    """(N, A) rewards minus the mean of each state's allowed rewards (NaN masked)."""
    r = np.where(states.mask, states.rewards, np.nan)
    return np.asarray(r - np.nanmean(r, axis=1, keepdims=True))


@dataclass(frozen=True)
class PoseTable:
    """Per object sums of a per-state quantity by (initial bucket, action)."""

    sums: NDArray[np.float64]  # (O, A, A)
    counts: NDArray[np.float64]  # (O, A, A)
    objects: tuple[str, ...]

    @classmethod
    def fit(cls, states: StateSet, values: NDArray[np.float64]) -> PoseTable:
        n_obj, A = len(states.object_names), states.n_actions
        sums = np.zeros((n_obj, A, A))
        counts = np.zeros((n_obj, A, A))
        ok = np.isfinite(values) & states.mask
        v = np.where(ok, values, 0.0)
        np.add.at(sums, (states.object_idx, states.action), v)
        np.add.at(counts, (states.object_idx, states.action), ok.astype(np.float64))
        return cls(sums, counts, states.object_names)

    def lookup(self, leave_out: int | None = None) -> tuple[NDArray[np.float64],
                                                            NDArray[np.float64]]:
        """(A, A) mean by (initial bucket, action) and (A,) mean by action, optionally
        without object ``leave_out``; the action mean fills buckets with no state."""
        s, c = self.sums.sum(axis=0), self.counts.sum(axis=0)
        if leave_out is not None:
            s, c = s - self.sums[leave_out], c - self.counts[leave_out]
        marginal = np.where(c.sum(axis=0) > 0, s.sum(axis=0) / np.maximum(c.sum(axis=0), 1),
                            np.nan)
        marginal = np.where(np.isfinite(marginal), marginal, np.nanmean(marginal)
                            if np.isfinite(marginal).any() else 0.0)
        table = np.where(c > 0, s / np.maximum(c, 1), marginal[None, :])
        return table, marginal


@dataclass
class LookupMethod:
    """Mean training reward of (initial bucket, action)."""

    name: str = "lookup (bucket, action)"
    privileged: bool = False
    table: NDArray[np.float64] | None = None

    def fit(self, states: StateSet) -> LookupMethod:
        self.table = PoseTable.fit(states, np.where(states.mask, states.rewards, np.nan)
                                   ).lookup()[0]
        return self

    def scores(self, states: StateSet) -> NDArray[np.float64]:
        if self.table is None:
            raise ConfigError("LookupMethod.fit() first")
        return np.asarray(self.table[states.action])


@dataclass
class BestFixedMethod:
    """The action of highest mean training reward (the next allowed one where masked).

    ``marginal`` is each action's mean training reward; an action never allowed in
    training ranks below every other (as in
    :class:`trainer.policy.baselines.BestFixedBaseline`, whose choices it shares), with a
    finite score one below the lowest mean so that the score tables stay finite."""

    name: str = "best fixed action"
    privileged: bool = False
    marginal: NDArray[np.float64] | None = None

    def fit(self, states: StateSet) -> BestFixedMethod:
        t = PoseTable.fit(states, np.where(states.mask, states.rewards, np.nan))
        sums, counts = t.sums.sum(axis=(0, 1)), t.counts.sum(axis=(0, 1))
        mean = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
        floor = float(np.nanmin(mean)) - 1.0 if np.isfinite(mean).any() else 0.0
        self.marginal = np.where(np.isfinite(mean), mean, floor)
        return self

    def scores(self, states: StateSet) -> NDArray[np.float64]:
        if self.marginal is None:
            raise ConfigError("BestFixedMethod.fit() first")
        return np.broadcast_to(self.marginal, (states.n_states, states.n_actions)).copy()


# ------------------------------------------------------------------ feature policy
def _pose_geometry(grid: ActionGrid) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                              NDArray[np.float64]]:
    """(A, A) angle between views (rad), (A, A) yaw difference (rad), (A,) pitch in [-1, 1]."""
    ang = np.radians(angle_matrix_deg(grid))
    yaw = np.array([grid.centre_angles_rad(a)[0] for a in range(grid.n_actions)])
    pitch_bucket = np.array([grid.split(a)[1] for a in range(grid.n_actions)], dtype=np.float64)
    pitch = 2.0 * (pitch_bucket + 0.5) / grid.n_pitch - 1.0
    dyaw = yaw[None, :] - yaw[:, None]
    return ang, dyaw, pitch


def feature_names(feature_set: FeatureSet, n_radii: int) -> tuple[str, ...]:
    pose = ("prior", "prior_action", "angle", "cos_dyaw", "sin_dyaw", "pitch_from", "pitch_to")
    view = (*CloudFeatures.names(n_radii), *DIRECTIONAL_NAMES)
    if feature_set == "pose":
        return pose
    if feature_set == "view_only":
        return ("angle", "cos_dyaw", "sin_dyaw", "pitch_from", "pitch_to", *view)
    return (*pose, *view)


@dataclass(frozen=True)
class StateObservation:
    """What the policy sees of one state: the last view's bucket, the cloud's features
    and the per-candidate directional features."""

    last_action: int
    cloud: CloudFeatures
    directional: NDArray[np.float64]  # (A, len(DIRECTIONAL_NAMES))


def pair_rows(
    feature_set: FeatureSet, obs: list[StateObservation], prior: NDArray[np.float64],
    prior_action: NDArray[np.float64], grid: ActionGrid,
) -> NDArray[np.float64]:
    """(N * A, F) feature rows, state-major. ``prior`` (N, A) and ``prior_action`` (A,)
    (or (N, A)) are the pose tables' values for each state."""
    ang, dyaw, pitch = _pose_geometry(grid)
    A = grid.n_actions
    rows = []
    pa = np.broadcast_to(prior_action, (len(obs), A))
    for i, o in enumerate(obs):
        s = o.last_action
        cols = []
        if feature_set != "view_only":
            cols += [prior[i], pa[i]]
        cols += [ang[s], np.cos(dyaw[s]), np.sin(dyaw[s]), np.full(A, pitch[s]), pitch]
        if feature_set != "pose":
            cv = o.cloud.vector()
            cols += [np.full(A, v) for v in cv]
            cols += [o.directional[:, k] for k in range(o.directional.shape[1])]
        rows.append(np.stack(cols, axis=1))
    return np.concatenate(rows) if rows else np.zeros((0, len(feature_names(feature_set, 3))))


def state_observations(states: StateSet, objects: Mapping[str, BenchObject]
                       ) -> list[StateObservation]:
    out = []
    for o, a in zip(states.object_idx, states.action, strict=True):
        obj = objects[states.object_names[int(o)]]
        if obj.features is None:
            raise ConfigError(f"{obj.name}: no view features")
        out.append(StateObservation(int(a), obj.features.cloud[int(a)],
                                    obj.features.directional[int(a)]))
    return out


@dataclass
class FeaturePolicy:
    """Gradient-boosted trees on (state, action) features (see the module)."""

    grid: ActionGrid
    feature_set: FeatureSet = "view"
    residual: bool = False  # fit z - prior and predict prior + trees (needs the prior)
    # "spread": each state's rows weigh its reward spread (the std of its rewards), as the
    # normalised score does (it sums rewards over states); "none": every state alike
    weighting: Weighting = "none"
    # "z": rewards standardised per state; "centred": minus the state's mean only, so
    # that states weigh by their spread as in the normalised score's sums
    target: Target = "z"
    max_iter: int = 300
    learning_rate: float = 0.05
    max_leaf_nodes: int = 31
    l2: float = 1.0
    seed: int = 0
    privileged: bool = False
    model: object | None = field(default=None, repr=False)
    pose: PoseTable | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.residual and self.feature_set == "view_only":
            raise ConfigError("a residual policy needs the prior: feature_set 'pose' or 'view'")

    @property
    def name(self) -> str:
        return f"policy (trees, {self.feature_set}{', residual' if self.residual else ''})"

    def fit(self, states: StateSet, objects: Mapping[str, BenchObject]) -> FeaturePolicy:
        from sklearn.ensemble import HistGradientBoostingRegressor

        z = (standardised_rewards(states) if self.target == "z"
             else centred_rewards(states))
        self.pose = PoseTable.fit(states, z)
        prior = np.zeros((states.n_states, states.n_actions))
        prior_a = np.zeros((states.n_states, states.n_actions))
        for k in range(len(states.object_names)):
            rows = np.flatnonzero(states.object_idx == k)
            t, m = self.pose.lookup(leave_out=k)
            prior[rows] = t[states.action[rows]]
            prior_a[rows] = m
        x = pair_rows(self.feature_set, state_observations(states, objects), prior, prior_a,
                      self.grid)
        keep = np.isfinite(z).reshape(-1)
        target = (z - prior) if self.residual else z
        weight = None
        if self.weighting == "spread":
            sd = np.nanstd(np.where(states.mask, states.rewards, np.nan), axis=1)
            w = np.broadcast_to((sd / max(float(np.mean(sd)), 1e-9))[:, None], z.shape)
            weight = w.reshape(-1)[keep]
        model = HistGradientBoostingRegressor(
            max_iter=self.max_iter, learning_rate=self.learning_rate,
            max_leaf_nodes=self.max_leaf_nodes, l2_regularization=self.l2,
            early_stopping=False, random_state=self.seed)
        model.fit(x[keep], target.reshape(-1)[keep], sample_weight=weight)
        self.model = model
        return self

    def score_observations(self, obs: list[StateObservation]) -> NDArray[np.float64]:
        if self.model is None or self.pose is None:
            raise ConfigError("FeaturePolicy.fit() first")
        t, m = self.pose.lookup()
        prior = t[[o.last_action for o in obs]]
        x = pair_rows(self.feature_set, obs, prior, m, self.grid)
        pred = self.model.predict(x)  # type: ignore[attr-defined]
        out = np.asarray(pred, dtype=np.float64).reshape(len(obs), self.grid.n_actions)
        return out + prior if self.residual else out

    def scores(self, states: StateSet, objects: Mapping[str, BenchObject]) -> NDArray[np.float64]:
        return self.score_observations(state_observations(states, objects))


def _standardise_rows(s: NDArray[np.float64]) -> NDArray[np.float64]:
    mu = s.mean(axis=1, keepdims=True)
    sd = s.std(axis=1, keepdims=True)
    return np.asarray((s - mu) / np.where(sd > 1e-12, sd, 1.0))


@dataclass
class EnsemblePolicy:
    """Feature policies fitted on the same states; a state's scores are the mean of the
    members' scores standardised within the state (only each member's ranking of the
    candidates counts, whatever its target's scale)."""

    members: tuple[FeaturePolicy, ...]
    privileged: bool = False

    def __post_init__(self) -> None:
        if len(self.members) < 2:
            raise ConfigError(f"an ensemble needs >= 2 members, got {len(self.members)}")
        if len({m.grid for m in self.members}) != 1:
            raise ConfigError("the ensemble's members are on different grids")

    @property
    def grid(self) -> ActionGrid:
        return self.members[0].grid

    @property
    def pose(self) -> PoseTable | None:
        """The members' pose table (all were fitted on the same states)."""
        return self.members[0].pose

    @property
    def name(self) -> str:
        return "policy (ensemble of " + ", ".join(m.name for m in self.members) + ")"

    def fit(self, states: StateSet, objects: Mapping[str, BenchObject]) -> EnsemblePolicy:
        for m in self.members:
            m.fit(states, objects)
        return self

    def score_observations(self, obs: list[StateObservation]) -> NDArray[np.float64]:
        parts = [_standardise_rows(m.score_observations(obs)) for m in self.members]
        return np.asarray(np.mean(parts, axis=0))

    def scores(self, states: StateSet, objects: Mapping[str, BenchObject]) -> NDArray[np.float64]:
        return self.score_observations(state_observations(states, objects))


Policy = FeaturePolicy | EnsemblePolicy


def describe(policy: Policy) -> str:
    if isinstance(policy, EnsemblePolicy):
        return ("mean of the standardised scores of: "
                + "; ".join(describe(m) for m in policy.members))
    kind = "residual on the lookup prior, " if policy.residual else ""
    if policy.weighting != "none":
        kind += f"{policy.weighting}-weighted states, "
    if policy.target != "z":
        kind += f"{policy.target} rewards, "
    return (f"{kind}{policy.feature_set} features, {policy.max_iter} trees, "
            f"lr {policy.learning_rate:g}, {policy.max_leaf_nodes} leaves, l2 {policy.l2:g}")


