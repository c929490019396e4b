"""Building blocks of the catalogue builders: manifold3d primitives and the tube sweep.

Conventions: metres; a builder returns a ``manifold3d.Manifold`` or a (vertices (V, 3),
faces (F, 3)) pair with outward normals; it need not be centred (the catalogue centres
every mesh on its bounding-box centre). ``-y`` is up in the canonical orientation.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

SEGMENTS = 48  # circular segments of round features

Arrays = tuple[NDArray[np.float64], NDArray[np.int64]]
Builder = Callable[[], Any]  # -> a Manifold or Arrays
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class ObjectSpec:
    """One catalogue object. ``family``: its shape family (the benchmark splits the
    catalogue by family). ``held_out``: legacy flag of the first catalogue, kept for old
    scripts; nothing should depend on it (use the family)."""

    name: str
    family: str
    description: str
    held_out: bool = False


def manifold() -> Any:
    import manifold3d

    return manifold3d


def to_arrays(man: Any) -> Arrays:
    mesh = man.to_mesh()
    verts = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
    faces = np.asarray(mesh.tri_verts, dtype=np.int64)
    return verts, faces


def box(sx: float, sy: float, sz: float, at: Sequence[float] = (0, 0, 0)) -> Any:
    return manifold().Manifold.cube((sx, sy, sz), True).translate(tuple(at))


def cyl(radius: float, length: float, axis: str, at: Sequence[float] = (0, 0, 0),
        *, segments: int = SEGMENTS) -> Any:
    """A centred cylinder along ``axis`` ('x', 'y' or 'z')."""
    c = manifold().Manifold.cylinder(length, radius, -1.0, segments, True)
    if axis == "x":
        c = c.rotate((0, 90, 0))
    elif axis == "y":
        c = c.rotate((90, 0, 0))
    return c.translate(tuple(at))


def sphere(radius: float, at: Sequence[float] = (0, 0, 0), *, segments: int = 24) -> Any:
    return manifold().Manifold.sphere(radius, segments).translate(tuple(at))


def strut(a: Sequence[float], b: Sequence[float], radius: float, *,
          segments: int = 16) -> Any:
    """A cylinder of ``radius`` from point ``a`` to point ``b``."""
    pa, pb = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    d = pb - pa
    length = float(np.linalg.norm(d))
    w = d / length
    helper = np.array([1.0, 0, 0]) if abs(w[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(helper, w)
    u /= np.linalg.norm(u)
    v = np.cross(w, u)
    mat = np.column_stack([u, v, w, pa])  # 3x4: local z -> along a..b
    c = manifold().Manifold.cylinder(length, radius, -1.0, segments, False)
    return c.transform(mat)


def union(parts: list[Any]) -> Any:
    return manifold().Manifold.batch_boolean(parts, manifold().OpType.Add)


def revolve_y(profile: Sequence[tuple[float, float]], *, segments: int = SEGMENTS,
              degrees: float = 360.0) -> Any:
    """Revolve a closed (radius, height) polygon about the y axis, height pointing up
    (towards -y): height 0 at y = 0, height h at y = -h."""
    m = manifold()
    solid = m.Manifold.revolve(m.CrossSection([np.asarray(profile, dtype=np.float64)]),
                               segments, degrees)
    return solid.rotate((90, 0, 0))  # revolve axis z -> -y


def ring_handle(inner_radius: float, wire_radius: float, at_x: float) -> Any:
    """A half-torus handle in the xy plane on the +x side, its ends at x = ``at_x``."""
    m = manifold()
    handle = m.Manifold.revolve(m.CrossSection.circle(wire_radius, 24).translate(
        (inner_radius + wire_radius, 0)), SEGMENTS, 180.0)
    return handle.rotate((0, 0, -90)).translate((at_x, 0, 0))


def tube_along(curve: NDArray[np.float64], radius: float, ring: int = 16) -> Arrays:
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


def torus_knot_curve(p: int, q: int, scale: float, n: int = 360,
                     lift: float = 1.2) -> NDArray[np.float64]:
    """The (p, q) torus knot, turned in its plane so that its outermost strand crosses
    the top of the yaw axis."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    r = 2.0 + np.cos(q * t)
    return scale * np.stack([r * np.sin(p * t), -r * np.cos(p * t), lift * np.sin(q * t)], -1)


def smooth_min(a: float, b: float, k: float) -> float:
    """Polynomial smooth minimum of two distances, blend radius ``k``."""
    h = min(max(0.5 + 0.5 * (b - a) / k, 0.0), 1.0)
    return b * (1 - h) + a * h - k * h * (1 - h)


def capsule_distance(p: Vec3, a: Vec3, b: Vec3, radius: float) -> float:
    """Signed distance (negative inside) from ``p`` to the capsule ``a``-``b``."""
    ab = (b[0] - a[0], b[1] - a[1], b[2] - a[2])
    ap = (p[0] - a[0], p[1] - a[1], p[2] - a[2])
    t = (ap[0] * ab[0] + ap[1] * ab[1] + ap[2] * ab[2]) / (ab[0] ** 2 + ab[1] ** 2 + ab[2] ** 2)
    t = min(max(t, 0.0), 1.0)
    return math.dist(p, (a[0] + t * ab[0], a[1] + t * ab[1], a[2] + t * ab[2])) - radius


def smooth_union_sdf(spheres: Sequence[tuple[Vec3, float]], k: float,
                     capsules: Sequence[tuple[Vec3, Vec3, float]] = ()
                     ) -> Callable[[float, float, float], float]:
    """Signed distance (positive inside) of a smooth union (blend radius ``k``) of
    spheres ``(centre, radius)`` and capsules ``(a, b, radius)``."""

    def sdf(x: float, y: float, z: float) -> float:
        p = (x, y, z)
        dists = [math.dist(p, c) - r for c, r in spheres]
        dists += [capsule_distance(p, a, b, r) for a, b, r in capsules]
        d = dists[0]
        for e in dists[1:]:
            d = smooth_min(d, e, k)
        return -d

    return sdf


def level_set(sdf: Callable[[float, float, float], float], half_extent_m: float,
              edge_m: float) -> Any:
    """The zero level set of ``sdf`` (positive inside) in a cube of ``half_extent_m``
    around the origin (the shape must lie inside it)."""
    h = half_extent_m
    return manifold().Manifold.level_set(sdf, (-h, -h, -h, h, h, h), edge_m)


def cap_holes(verts: NDArray[np.float64], faces: NDArray[np.int64]) -> Arrays:
    """Keep the largest piece of a mesh (faces connected through shared edges) and close
    each hole of its boundary with a fan of triangles from one of the hole's vertices,
    wound like the rest: watertight if the piece is manifold with simple boundary loops.
    Unused vertices are dropped."""
    import trimesh

    pieces: Any = trimesh.Trimesh(vertices=verts, faces=faces, process=False).split(
        only_watertight=False)
    main = max(pieces, key=lambda p: len(p.faces))
    keep = np.asarray(main.faces, dtype=np.int64)
    directed = {(int(a), int(b)) for f in keep for a, b in ((f[0], f[1]), (f[1], f[2]),
                                                              (f[2], f[0]))}
    nxt = {a: b for a, b in directed if (b, a) not in directed}  # boundary, as wound
    caps: list[tuple[int, int, int]] = []
    while nxt:
        start = min(nxt)
        loop = [start]
        while nxt[loop[-1]] != start:
            loop.append(nxt.pop(loop[-1]))
        nxt.pop(loop[-1])
        caps += [(loop[0], loop[i + 1], loop[i]) for i in range(1, len(loop) - 1)]
    cap_faces = np.asarray(caps, dtype=np.int64).reshape(-1, 3)
    return np.asarray(main.vertices, dtype=np.float64), np.concatenate([keep, cap_faces])


def polar(radius: float, angle_rad: float) -> tuple[float, float]:
    return radius * math.cos(angle_rad), radius * math.sin(angle_rad)
