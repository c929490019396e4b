"""How an object sits on the simulated rig (its *mounting*), and the mounted object
the simulator renders.

A real object is glued to the rod in whatever orientation it was picked up; so is a
simulated one: with ``--mounting random`` (the default of ``nbv-capture run --sim``) the
canonical mesh (centred, :mod:`daemon.sim.catalogue`) is turned by a uniformly random
rotation derived from the object's name, then re-centred on the bounding-box centre of
the turned mesh (which sits on both motor axes). ``--mounting canonical`` keeps the
catalogue orientation (rotation identity, no translation).

Derivation (stable, no generator state): attempt ``k = 0, 1, ...`` takes three uniform
numbers ``u1, u2, u3`` from ``sha256("topo-nbv/mounting/v1" \\0 name \\0 k)``
(:func:`daemon.seeds.name_uniforms`) and builds the unit quaternion of Shoemake's
uniform rotation ``(sqrt(1-u1) sin 2 pi u2, sqrt(1-u1) cos 2 pi u2, sqrt(u1) sin 2 pi u3,
sqrt(u1) cos 2 pi u3)`` (x, y, z, w). The first attempt whose turned mesh the yaw axis
meets from above (so the rod can be glued into it, :func:`daemon.sim.scene.rod_attachment_y`)
is the mounting; a ring turned so that the axis runs through its hole is skipped.

The mounted mesh is ``vertices_mounted = vertices_canonical @ R.T + t`` (metres, object
frame), float32: exactly what the simulated camera renders and what the recording
carries as its ground truth (:mod:`recordings.meshio`).

Working volume: the rig turns the object about two axes and the camera crops an
axis-aligned cube of half-extent ``h`` around the object centre, so the object is seen
whole at every pose only if it stays inside the ball of radius ``h`` about its centre;
:func:`check_fits` refuses an object that reaches further than ``h - FIT_MARGIN_M``.
"""

from __future__ import annotations

import enum
import hashlib
import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from daemon.errors import ConfigError
from daemon.seeds import name_uniforms

log = logging.getLogger(__name__)

MOUNTING_SALT = "topo-nbv/mounting/v1"
MAX_ATTEMPTS = 64
FIT_MARGIN_M = 0.002  # room for the per-capture pose error (about 0.5 mm, 0.3 degrees)

Mesh32 = tuple[NDArray[np.float32], NDArray[np.int32]]


class MountingMode(enum.Enum):
    CANONICAL = "canonical"
    RANDOM = "random"


@dataclass(frozen=True)
class Mounting:
    """A rigid placement of the canonical mesh: ``p_mounted = rotation @ p + translation_m``."""

    rotation: tuple[tuple[float, float, float], ...]  # 3x3, row-major
    translation_m: tuple[float, float, float]
    mode: MountingMode = MountingMode.RANDOM
    attempt: int = 0  # the derivation attempt that was kept (random mountings)

    @staticmethod
    def canonical() -> Mounting:
        eye = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
        return Mounting(eye, (0.0, 0.0, 0.0), MountingMode.CANONICAL)

    @property
    def matrix(self) -> NDArray[np.float64]:
        """The 4x4 homogeneous transform mounted <- canonical."""
        T = np.eye(4)
        T[:3, :3] = np.asarray(self.rotation, dtype=np.float64)
        T[:3, 3] = self.translation_m
        return T

    def apply(self, vertices: NDArray[Any]) -> NDArray[np.float32]:
        """Mounted float32 vertices of canonical ``vertices`` (V, 3)."""
        R = np.asarray(self.rotation, dtype=np.float64)
        v = np.asarray(vertices, dtype=np.float64) @ R.T + np.asarray(self.translation_m)
        return np.ascontiguousarray(v, dtype=np.float32)

    def to_json(self) -> str:
        """``{"rotation": [[...], [...], [...]], "translation_m": [x, y, z]}`` (the
        ``object_mounting`` metadata value)."""
        return json.dumps({"rotation": [list(r) for r in self.rotation],
                           "translation_m": list(self.translation_m)},
                          separators=(", ", ": "))


def rotation_from_uniforms(u1: float, u2: float, u3: float) -> NDArray[np.float64]:
    """Shoemake's uniformly distributed rotation matrix from three uniforms in [0, 1)."""
    a, b = math.sqrt(1.0 - u1), math.sqrt(u1)
    x, y = a * math.sin(2 * math.pi * u2), a * math.cos(2 * math.pi * u2)
    z, w = b * math.sin(2 * math.pi * u3), b * math.cos(2 * math.pi * u3)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def mounting_rotation(name: str, attempt: int = 0) -> NDArray[np.float64]:
    """The random rotation of ``name``'s attempt ``attempt`` (see the module)."""
    u1, u2, u3 = name_uniforms(name, MOUNTING_SALT, attempt, 3)
    return rotation_from_uniforms(u1, u2, u3)


def _placed(rotation: NDArray[np.float64], vertices: NDArray[Any],
            mode: MountingMode, attempt: int) -> Mounting:
    turned = np.asarray(vertices, dtype=np.float64) @ rotation.T
    centre = (turned.min(axis=0) + turned.max(axis=0)) / 2.0
    rows = tuple((float(r[0]), float(r[1]), float(r[2])) for r in rotation)
    t = (float(-centre[0]), float(-centre[1]), float(-centre[2]))
    return Mounting(rows, t, mode, attempt)


def mount(name: str, mesh: tuple[NDArray[Any], NDArray[Any]],
          mode: MountingMode) -> tuple[Mounting, Mesh32]:
    """The mounting of object ``name`` with canonical ``mesh`` and the mounted mesh
    (float32 vertices, int32 faces)."""
    from daemon.sim.scene import rod_attachment_y

    verts, faces = mesh
    faces32 = np.ascontiguousarray(faces, dtype=np.int32)
    if mode is MountingMode.CANONICAL:
        m = Mounting.canonical()
        return m, (m.apply(verts), faces32)
    for attempt in range(MAX_ATTEMPTS):
        m = _placed(mounting_rotation(name, attempt), verts, mode, attempt)
        mounted = (m.apply(verts), faces32)
        if rod_attachment_y(mounted) != 0.0:
            if attempt:
                log.info("event=mounting object=%s attempt=%d (the yaw axis missed the "
                         "object in %d earlier orientations)", name, attempt, attempt)
            return m, mounted
    raise ConfigError(f"object {name!r}: the yaw axis misses it in {MAX_ATTEMPTS} random "
                      "orientations, the rod cannot be attached (use --mounting canonical)")


def reach_m(vertices: NDArray[Any]) -> float:
    """How far the mesh reaches from the object centre (metres)."""
    v = np.asarray(vertices, dtype=np.float64)
    return float(np.sqrt((v * v).sum(axis=1).max())) if len(v) else 0.0


def extent_mm(vertices: NDArray[Any]) -> str:
    v = np.asarray(vertices, dtype=np.float64)
    e = (v.max(axis=0) - v.min(axis=0)) * 1000.0
    return f"{e[0]:.1f} x {e[1]:.1f} x {e[2]:.1f} mm"


def working_radius_m(crop_half_extent_m: float) -> float:
    """The largest reach an object may have with this crop (see the module)."""
    return crop_half_extent_m - FIT_MARGIN_M


def check_fits(what: str, vertices: NDArray[Any], crop_half_extent_m: float,
               hint: str = "use a larger [crop] half_extent_m in the camera config") -> None:
    """Raise :class:`ConfigError` if the (centred) mesh leaves the working volume."""
    reach, limit = reach_m(vertices), working_radius_m(crop_half_extent_m)
    if reach > limit:
        raise ConfigError(
            f"{what} ({extent_mm(vertices)}) reaches {reach * 1000:.1f} mm from its centre, "
            f"more than the {limit * 1000:.1f} mm the working volume allows (the camera "
            f"crops a cube of +-{crop_half_extent_m * 1000:.1f} mm around the object centre "
            f"and the rig turns the object, less a {FIT_MARGIN_M * 1000:g} mm margin); {hint}")


@dataclass(frozen=True)
class MountedObject:
    """The object on the simulated rig: what the camera renders and the session records.

    ``source``: ``catalogue`` or ``mesh:<file name>``; ``vertices``/``faces``: the
    mounted mesh (float32 metres in the object frame, int32), read-only."""

    name: str
    family: str
    source: str
    mounting: Mounting
    vertices: NDArray[np.float32]
    faces: NDArray[np.int32]
    note: str = ""  # e.g. how much --fit scaled a user's mesh

    @property
    def mesh(self) -> Mesh32:
        return self.vertices, self.faces

    def mesh_sha256(self) -> str:
        """Hash of the mounted mesh (its float32 vertices and int32 faces)."""
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.vertices, dtype="<f4").tobytes())
        h.update(np.ascontiguousarray(self.faces, dtype="<i4").tobytes())
        return h.hexdigest()

    def metadata(self) -> dict[str, str]:
        """The session's ``extra`` keys describing the object (recordings/FORMAT.md)."""
        return {"object_family": self.family, "object_source": self.source,
                "object_mounting": self.mounting.to_json(),
                "object_mesh_sha256": self.mesh_sha256()}

    def ground_truth_ply(self) -> bytes:
        """The ``ground_truth_mesh.ply`` attachment: the mounted mesh, binary PLY."""
        from recordings.meshio import write_ply_mesh

        return write_ply_mesh(self.vertices, self.faces, comments=[
            f"object {self.name}", f"family {self.family}", f"source {self.source}",
            "frame object (recordings.rig), metres, mounted as rendered"])

    def check_fits(self, crop_half_extent_m: float) -> None:
        check_fits(f"object {self.name!r} as mounted", self.vertices, crop_half_extent_m)


def _read_only(obj: MountedObject) -> MountedObject:
    obj.vertices.setflags(write=False)
    obj.faces.setflags(write=False)
    return obj


def mount_catalogue_object(name: str, mode: MountingMode) -> MountedObject:
    """Catalogue object ``name`` mounted (raises UnknownObjectError for other names)."""
    from daemon.sim.catalogue import mesh_arrays, object_spec

    spec = object_spec(name)
    mounting, (verts, faces) = mount(name, mesh_arrays(name), mode)
    return _read_only(MountedObject(name, spec.family, "catalogue", mounting, verts, faces))


def mount_user_mesh(path: Path, units: str, name: str, mode: MountingMode, *,
                    crop_half_extent_m: float, fit: bool = False) -> MountedObject:
    """A user's mesh file converted to metres, centred, mounted (seeded by ``name``),
    checked against (or with ``fit``: scaled down into) the working volume."""
    from daemon.sim.user_mesh import load_user_mesh

    verts, faces = load_user_mesh(path, units)
    note = ""
    limit = working_radius_m(crop_half_extent_m)
    _, (trial, _) = mount(name, (verts, faces), mode)
    reach = reach_m(trial)
    if fit and reach > limit:
        scale = limit / reach * (1 - 1e-6)
        verts = verts * scale
        note = (f"--fit scaled {path.name} by {scale:.4g} ({extent_mm(trial)} -> "
                f"{extent_mm(trial * scale)}) to fit the working volume")
        log.warning("event=mesh_fitted %s", note)
    mounting, (mverts, mfaces) = mount(name, (verts, faces), mode)
    check_fits(f"mesh {path.name} in {units}" + (" as mounted" if mode is
               MountingMode.RANDOM else ""), mverts, crop_half_extent_m,
               hint="check --mesh-units, or pass --fit to scale it down")
    return _read_only(MountedObject(name, "user", f"mesh:{path.name}", mounting, mverts,
                                    mfaces, note))
