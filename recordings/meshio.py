"""Triangle meshes as binary PLY: the ground-truth attachment of simulated sessions.

A session captured on the simulated rig carries, in every segment, the attachment
:data:`GROUND_TRUTH_ATTACHMENT` (``ground_truth_mesh.ply``): the object's mesh exactly
as the simulator rendered it (mounted on the rod), in the object frame of
:mod:`recordings.rig`, in metres. The format is the smallest standard PLY a mesh tool
reads (trimesh, Open3D, MeshLab, Blender)::

    ply
    format binary_little_endian 1.0
    comment <free text, optional, any number>
    element vertex V
    property float x
    property float y
    property float z
    element face F
    property list uchar int vertex_indices
    end_header
    V x (float32 x, y, z) then F x (uint8 3, int32 a, b, c), little endian

Faces are triangles wound counter-clockwise seen from outside (outward normals).
:func:`write_ply_mesh` writes exactly this; :func:`read_ply_mesh` reads it back (and
also float64 vertices and any integer count/index types); anything else (ASCII or big
endian, extra properties, quads, a truncated body, indices out of range) raises
:class:`recordings.errors.MeshFormatError` naming what is wrong. numpy only.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from recordings.errors import MeshFormatError

GROUND_TRUTH_ATTACHMENT = "ground_truth_mesh.ply"

_SCALARS = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2",
            "int16": "i2", "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4",
            "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
            "float64": "f8"}
_MAX_HEADER = 64 * 1024


def write_ply_mesh(vertices: ArrayLike, faces: ArrayLike,
                   comments: Sequence[str] = ()) -> bytes:
    """Binary little-endian PLY of a triangle mesh: float32 vertices (V, 3), int32 faces
    (F, 3). ``comments``: header comment lines (no newlines)."""
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or not np.issubdtype(v.dtype, np.number):
        raise MeshFormatError(f"vertices must be a numeric (V, 3) array, got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise MeshFormatError(f"faces must be an integer (F, 3) array, got shape {f.shape} "
                              f"of {f.dtype}")
    if not np.all(np.isfinite(v)):
        raise MeshFormatError("vertices must be finite")
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise MeshFormatError(f"face indices must be in 0..{len(v) - 1}, got "
                              f"{f.min()}..{f.max()}")
    for c in comments:
        if "\n" in c or "\r" in c:
            raise MeshFormatError(f"a PLY comment cannot hold a line break: {c!r}")
    header = ["ply", "format binary_little_endian 1.0", *(f"comment {c}" for c in comments),
              f"element vertex {len(v)}", "property float x", "property float y",
              "property float z", f"element face {len(f)}",
              "property list uchar int vertex_indices", "end_header"]
    face_rec = np.empty(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face_rec["n"] = 3
    face_rec["i"] = f
    return ("\n".join(header) + "\n").encode("ascii") + \
        np.ascontiguousarray(v, dtype="<f4").tobytes() + face_rec.tobytes()


def _parse_header(blob: bytes) -> tuple[list[str], int]:
    end = blob.find(b"\nend_header", 0, _MAX_HEADER)
    if not blob.startswith(b"ply") or end < 0:
        raise MeshFormatError("not a PLY file (no 'ply' magic or no 'end_header' in the "
                              f"first {_MAX_HEADER} bytes)")
    nl = blob.find(b"\n", end + 1)
    if nl < 0:
        raise MeshFormatError("PLY header does not end with a newline")
    try:
        text = blob[:end].decode("ascii")
    except UnicodeDecodeError as exc:
        raise MeshFormatError("PLY header is not ASCII") from exc
    lines = [ln.strip() for ln in text.replace("\r", "").split("\n")]
    return [ln for ln in lines if ln and not ln.startswith(("comment", "obj_info"))], nl + 1


def read_ply_mesh(blob: bytes) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Vertices float64 (V, 3) and triangle faces int64 (F, 3) of a binary
    little-endian PLY (as :func:`write_ply_mesh` writes)."""
    lines, offset = _parse_header(bytes(blob))
    if len(lines) < 2 or lines[1] != "format binary_little_endian 1.0":
        fmt = lines[1] if len(lines) > 1 else "none"
        raise MeshFormatError(f"PLY format must be 'binary_little_endian 1.0', got {fmt!r}")
    elements: list[tuple[str, int, list[list[str]]]] = []
    for ln in lines[2:]:
        words = ln.split()
        if words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements:
            elements[-1][2].append(words[1:])
        else:
            raise MeshFormatError(f"unexpected PLY header line {ln!r}")
    names = [e[0] for e in elements]
    if names != ["vertex", "face"]:
        raise MeshFormatError(f"PLY elements must be 'vertex' then 'face', got {names}")
    (_, n_v, v_props), (_, n_f, f_props) = elements
    if [p[-1] for p in v_props] != ["x", "y", "z"] or any(
            len(p) != 2 or p[0] not in _SCALARS for p in v_props):
        raise MeshFormatError(f"PLY vertices must have exactly the scalar properties x, y, "
                              f"z, got {[' '.join(p) for p in v_props]}")
    if len(f_props) != 1 or len(f_props[0]) != 4 or f_props[0][0] != "list" \
            or f_props[0][3] not in ("vertex_indices", "vertex_index") \
            or f_props[0][1] not in _SCALARS or f_props[0][2] not in _SCALARS:
        raise MeshFormatError("PLY faces must have one property 'list <count type> <index "
                              f"type> vertex_indices', got {[' '.join(p) for p in f_props]}")
    v_dtype = np.dtype([(p[1], "<" + _SCALARS[p[0]]) for p in v_props])
    count_t, index_t = _SCALARS[f_props[0][1]], _SCALARS[f_props[0][2]]
    f_dtype = np.dtype([("n", "<" + count_t), ("i", "<" + index_t, (3,))])
    need = n_v * v_dtype.itemsize + n_f * f_dtype.itemsize
    body = memoryview(blob)[offset:]
    if len(body) != need:
        raise MeshFormatError(f"PLY body holds {len(body)} bytes, {n_v} vertices and {n_f} "
                              f"triangles need {need} (truncated, or not all faces are "
                              "triangles)")
    vr = np.frombuffer(body, dtype=v_dtype, count=n_v)
    verts = np.stack([vr["x"], vr["y"], vr["z"]], axis=1).astype(np.float64)
    fr = np.frombuffer(body, dtype=f_dtype, count=n_f, offset=n_v * v_dtype.itemsize)
    if n_f and np.any(fr["n"] != 3):
        raise MeshFormatError("PLY faces must all be triangles")
    faces = fr["i"].astype(np.int64)
    if faces.size and (faces.min() < 0 or faces.max() >= n_v):
        raise MeshFormatError(f"PLY face indices run outside 0..{n_v - 1}")
    if not np.all(np.isfinite(verts)):
        raise MeshFormatError("PLY vertices are not all finite")
    return verts, faces.reshape(-1, 3)


def read_ground_truth(attachments: Mapping[str, bytes]
                      ) -> tuple[NDArray[np.float64], NDArray[np.int64]] | None:
    """The ground-truth mesh of a session from its attachments
    (``SessionReader.attachments()``); None when it has none (a real rig)."""
    blob = attachments.get(GROUND_TRUTH_ATTACHMENT)
    return None if blob is None else read_ply_mesh(blob)
