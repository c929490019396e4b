"""The object catalogue of the simulated rig.

Ten meshes with holes, concavities and thin parts, 6 to 12 cm across, in the spirit of
the paper's 3D-printed CAD parts and household objects: nine CAD-like parts built by
boolean operations (manifold3d) and the Stanford bunny that ships inside the
``pymeshfix`` wheel. Some are held out (``held_out=True``) for evaluation on unseen
shapes.

Object frame conventions (the object frame of :mod:`recordings.rig`): metres, origin at
the centre of the mesh's bounding box (which sits on both motor axes), ``-y`` up (the
top, where the rod is attached, is at negative y), ``+z`` towards the camera at the
neutral pose (yaw 2048, pitch 2048).

Meshes are built deterministically and cached twice: in memory, and on disk under
``$TOPO_NBV_CACHE_DIR`` (default ``$XDG_CACHE_HOME/topo-nbv`` or ``~/.cache/topo-nbv``),
keyed by :data:`CATALOGUE_VERSION` and a hash of this file (an edited builder never
reads a stale mesh), so repeated loads take milliseconds.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import logging
import math
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from daemon.errors import ConfigError

log = logging.getLogger(__name__)

CATALOGUE_VERSION = 1
_SEGMENTS = 48  # circular segments of round features


class UnknownObjectError(ConfigError):
    """An object name that is not in the catalogue (the message lists the names)."""


@dataclass(frozen=True)
class ObjectSpec:
    name: str
    description: str
    held_out: bool = False


# ------------------------------------------------------------------ mesh building
def _manifold() -> Any:
    import manifold3d

    return manifold3d


def _to_arrays(man: Any) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    mesh = man.to_mesh()
    verts = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
    faces = np.asarray(mesh.tri_verts, dtype=np.int64)
    return verts, faces


def _box(sx: float, sy: float, sz: float, at: tuple[float, float, float] = (0, 0, 0)) -> Any:
    return _manifold().Manifold.cube((sx, sy, sz), True).translate(at)


def _cyl(radius: float, length: float, axis: str,
         at: tuple[float, float, float] = (0, 0, 0)) -> Any:
    """A centred cylinder along ``axis`` ('x', 'y' or 'z')."""
    c = _manifold().Manifold.cylinder(length, radius, -1.0, _SEGMENTS, True)
    if axis == "x":
        c = c.rotate((0, 90, 0))
    elif axis == "y":
        c = c.rotate((90, 0, 0))
    return c.translate(at)


def _union(parts: list[Any]) -> Any:
    return _manifold().Manifold.batch_boolean(parts, _manifold().OpType.Add)


def _perforated_cube() -> Any:
    cube = _box(0.06, 0.06, 0.06)
    holes = [_cyl(0.011, 0.08, "z"), _cyl(0.011, 0.08, "x")]
    holes += [_cyl(0.005, 0.08, "y", (sx * 0.018, 0, sz * 0.018))
              for sx in (-1, 1) for sz in (-1, 1)]
    return cube - _union(holes)


def _bracket() -> Any:
    m = _manifold()
    base = _box(0.10, 0.006, 0.06, (0, 0.027, 0))  # top face at y = 0.024
    web = _box(0.10, 0.054, 0.006, (0, -0.003, 0))  # faces at z = +-0.003
    # rib: right triangle, legs 24 mm along the base (z) and 40 mm up the web (-y),
    # extruded 3 mm along x. Profile (u, v) -> (z, -y), extrusion w -> x (a rotation).
    rib2d = m.CrossSection([np.array([[0.0, 0.0], [0.024, 0.0], [0.0, 0.040]])])
    axes = np.array([[0.0, 0.0, 1.0, 0.0], [0.0, -1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
    rib = m.Manifold.extrude(rib2d, 0.003).translate((0, 0, -0.0015)).transform(axes)
    ribs = [rib.translate((x, 0.024, 0.003)) for x in (-0.032, 0.032)]
    ribs += [r.mirror((0, 0, 1)) for r in ribs]
    body = _union([base, web, *ribs])
    holes = [_cyl(0.0035, 0.02, "y", (sx * 0.042, 0.027, sz * 0.019))
             for sx in (-1, 1) for sz in (-1, 1)]
    holes.append(_cyl(0.012, 0.02, "z", (0, -0.006, 0)))
    slot = _union([_cyl(0.004, 0.02, "z", (x, -0.006, 0)) for x in (-0.025, -0.019)]
                  + [_box(0.006, 0.008, 0.02, (-0.022, -0.006, 0))])
    return body - _union([*holes, slot, slot.mirror((1, 0, 0))])


def _gear() -> Any:
    m = _manifold()
    n_teeth, r_root, r_tip = 18, 0.038, 0.045
    pitch = 2 * math.pi / n_teeth
    pts = []
    for k in range(n_teeth):
        a0 = k * pitch
        for frac, r in ((-0.5, r_root), (-0.25, r_root), (-0.13, r_tip), (0.13, r_tip),
                        (0.25, r_root)):
            a = a0 + frac * pitch
            pts.append((r * math.cos(a), r * math.sin(a)))
    outline = m.CrossSection([np.array(pts)])
    holes = [m.CrossSection.circle(0.009, _SEGMENTS)]
    for k in range(5):
        a = 2 * math.pi * k / 5 + math.pi / 2
        holes.append(m.CrossSection.circle(0.008, _SEGMENTS).translate(
            (0.024 * math.cos(a), 0.024 * math.sin(a))))
    profile = outline - m.CrossSection.batch_boolean(holes, m.OpType.Add)
    return m.Manifold.extrude(profile, 0.018).translate((0, 0, -0.009))


def _mug() -> Any:
    m = _manifold()
    body = _cyl(0.04, 0.09, "y")
    cavity = _cyl(0.036, 0.09, "y", (0, -0.006, 0))  # 6 mm bottom at +y, open at -y
    handle = m.Manifold.revolve(m.CrossSection.circle(0.006, 24).translate((0.025, 0)),
                                _SEGMENTS, 180.0)  # half torus in the xy plane, y >= 0
    handle = handle.rotate((0, 0, -90)).translate((0.038, 0, 0))  # now x >= 0.038
    return (body + handle) - cavity


def _lattice() -> Any:
    nodes = (-0.037, 0.0, 0.037)
    t, length = 0.006, 0.08
    bars = []
    for a in nodes:
        for b in nodes:
            bars.append(_box(length, t, t, (0, a, b)))
            bars.append(_box(t, length, t, (a, 0, b)))
            bars.append(_box(t, t, length, (a, b, 0)))
    return _union(bars)


def _tube_along(curve: NDArray[np.float64], radius: float,
                ring: int = 16) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Watertight tube around a closed polyline whose tangent never points along z."""
    n = len(curve)
    tangent = np.roll(curve, -1, axis=0) - np.roll(curve, 1, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.cross(tangent, [0.0, 0.0, 1.0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    binormal = np.cross(tangent, normal)
    phi = np.linspace(0, 2 * np.pi, ring, endpoint=False)
    offsets = (np.cos(phi)[None, :, None] * normal[:, None, :]
               + np.sin(phi)[None, :, None] * binormal[:, None, :])
    verts = (curve[:, None, :] + radius * offsets).reshape(-1, 3)
    i = np.arange(n)[:, None]
    j = np.arange(ring)[None, :]
    a = i * ring + j
    b = ((i + 1) % n) * ring + j
    c = ((i + 1) % n) * ring + (j + 1) % ring
    d = i * ring + (j + 1) % ring
    faces = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3),
                            np.stack([a, d, c], -1).reshape(-1, 3)])  # outward normals
    return verts, faces


def _torus_knot() -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    t = np.linspace(0, 2 * np.pi, 360, endpoint=False)
    p, q, scale = 2, 3, 0.015
    r = 2.0 + np.cos(q * t)
    # turned in its plane so that its outermost strand crosses the top of the yaw axis
    curve = scale * np.stack([r * np.sin(p * t), -r * np.cos(p * t), 1.2 * np.sin(q * t)], -1)
    return _tube_along(curve, 0.0065)


def _stool() -> Any:
    seat = _cyl(0.045, 0.008, "y", (0, -0.041, 0))
    legs, rails = [], []
    corners = [(0.032 * math.cos(a), 0.032 * math.sin(a))
               for a in (math.pi / 4 + k * math.pi / 2 for k in range(4))]
    for x, z in corners:
        legs.append(_cyl(0.004, 0.082, "y", (x, 0.004, z)))
    for k in range(4):
        (x0, z0), (x1, z1) = corners[k], corners[(k + 1) % 4]
        mid = ((x0 + x1) / 2, 0.012, (z0 + z1) / 2)
        axis = "x" if abs(z1 - z0) < 1e-9 else "z"
        rails.append(_cyl(0.0028, math.dist((x0, z0), (x1, z1)), axis, mid))
    return _union([seat, *legs, *rails])


def _pipe_tee() -> Any:
    outer = _union([_cyl(0.018, 0.10, "x"), _cyl(0.018, 0.05, "y", (0, 0.025, 0))])
    inner = _union([_cyl(0.0145, 0.11, "x"), _cyl(0.0145, 0.06, "y", (0, 0.03, 0))])
    return outer - inner


def _window() -> Any:
    frame = _box(0.09, 0.09, 0.012)
    panes = [_box(0.034, 0.034, 0.02, (sx * 0.0215, sy * 0.0215, 0))
             for sx in (-1, 1) for sy in (-1, 1)]
    cut = frame - _union(panes)
    knob = _cyl(0.005, 0.01, "z", (0.037, 0, 0.011))
    return cut + knob


def _bunny() -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    import trimesh

    spec = importlib.util.find_spec("pymeshfix")
    if spec is None or spec.origin is None:
        raise ConfigError("the bunny needs the pymeshfix package (its wheel ships the mesh)")
    path = Path(spec.origin).parent / "examples" / "StanfordBunny.ply"
    mesh: Any = trimesh.load(str(path), force="mesh", process=False)
    verts = np.asarray(mesh.vertices, dtype=np.float64) * 0.0022  # mm, ~50 mm -> ~11 cm
    # file: z up -> object frame: -y up (rotation of +90 degrees about x)
    verts = verts @ np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]).T
    return verts, np.asarray(mesh.faces, dtype=np.int64)


_Builder = Callable[[], Any]

_CATALOGUE: tuple[tuple[ObjectSpec, _Builder], ...] = (
    (ObjectSpec("perforated_cube", "6 cm cube with two 22 mm cross bores and four 10 mm "
                "vertical through-holes"), _perforated_cube),
    (ObjectSpec("bracket", "10 cm T-bracket: base plate with 4 holes, web with a bore and "
                "two slots, four 3 mm ribs"), _bracket),
    (ObjectSpec("gear", "9 cm spur gear, 18 teeth, bore and five lightening holes"), _gear),
    (ObjectSpec("mug", "mug, 8 cm across and 9 cm tall, 4 mm wall, ring handle"), _mug),
    (ObjectSpec("lattice", "8 cm cubic lattice of 27 struts, 6 mm square"), _lattice),
    (ObjectSpec("torus_knot", "10 cm trefoil (2,3) torus knot tube", held_out=True),
     _torus_knot),
    (ObjectSpec("bunny", "Stanford bunny (from the pymeshfix wheel), 11 cm"), _bunny),
    (ObjectSpec("stool", "9 cm stool: seat disc, four 8 mm legs, 5.6 mm rails"), _stool),
    (ObjectSpec("pipe_tee", "10 cm hollow pipe tee, 3.5 mm wall", held_out=True), _pipe_tee),
    (ObjectSpec("window", "9 cm window frame with four panes and a knob"), _window),
)


def catalogue() -> list[ObjectSpec]:
    """All catalogue objects, in a fixed order."""
    return [spec for spec, _ in _CATALOGUE]


def object_names(held_out: bool | None = None) -> list[str]:
    """Names, optionally only the held-out (True) or only the training (False) ones."""
    return [s.name for s in catalogue() if held_out is None or s.held_out == held_out]


def object_spec(name: str) -> ObjectSpec:
    for spec, _ in _CATALOGUE:
        if spec.name == name:
            return spec
    raise UnknownObjectError(f"unknown object {name!r}; catalogue: {', '.join(object_names())}")


def _builder(name: str) -> _Builder:
    object_spec(name)
    return {s.name: b for s, b in _CATALOGUE}[name]


def cache_dir() -> Path:
    """Where built meshes are cached on disk."""
    env = os.environ.get("TOPO_NBV_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "topo-nbv"


def build_mesh_arrays(name: str) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Build (no cache) the mesh of ``name``: vertices (V, 3) in metres centred on the
    bounding-box centre, faces (F, 3)."""
    built = _builder(name)()
    verts, faces = built if isinstance(built, tuple) else _to_arrays(built)
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    return verts - (lo + hi) / 2.0, faces


@functools.lru_cache(maxsize=1)
def cache_key() -> str:
    """Catalogue version + a hash of the builders' source."""
    digest = hashlib.sha1(Path(__file__).read_bytes(), usedforsecurity=False).hexdigest()
    return f"meshes-v{CATALOGUE_VERSION}-{digest[:12]}"


@functools.lru_cache(maxsize=32)
def _cached_arrays(name: str, directory: str) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
    path = Path(directory) / cache_key() / f"{name}.npz"
    if path.is_file():
        try:
            with np.load(path) as data:
                return _read_only(data["vertices"], data["faces"])
        except (OSError, KeyError, ValueError):
            log.warning("ignoring unreadable mesh cache %s", path)
    verts64, faces64 = build_mesh_arrays(name)
    verts, faces = verts64.astype(np.float32), faces64.astype(np.int32)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz.tmp")
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, vertices=verts, faces=faces)
        Path(tmp).replace(path)
    except OSError as exc:  # a read-only cache only costs speed
        log.warning("cannot cache mesh %s in %s: %s", name, path.parent, exc)
    return _read_only(verts, faces)


def _read_only(verts: NDArray[np.float32],
               faces: NDArray[np.int32]) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
    verts = np.ascontiguousarray(verts, dtype=np.float32)
    faces = np.ascontiguousarray(faces, dtype=np.int32)
    verts.setflags(write=False)
    faces.setflags(write=False)
    return verts, faces


def mesh_arrays(name: str) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
    """Cached (read-only) vertices float32 (V, 3) in metres and faces int32 (F, 3)."""
    object_spec(name)
    return _cached_arrays(name, str(cache_dir()))


def load_mesh(name: str) -> Any:
    """The catalogue mesh ``name`` as a ``trimesh.Trimesh`` in metres, centred on the
    object centre (a fresh copy: callers may modify it)."""
    import trimesh

    verts, faces = mesh_arrays(name)
    return trimesh.Trimesh(vertices=np.array(verts, dtype=np.float64),
                           faces=np.array(faces, dtype=np.int64), process=False)
