"""Reading one point cloud from a file (.npy, .ply, .pcd), failing loudly on bad input.

Used by every command that takes a cloud file (``nbv-train betti``, ``nbv-train
predict``). The PLY and PCD headers are parsed here and the data read with numpy, so a
file that is truncated, or whose header claims more points than it holds, is an error:
open3d reads such files into uninitialised memory with only a warning. (Only PCD's
``binary_compressed`` data, which needs LZF, is decoded by open3d, after its sizes are
checked against the header.)

Every problem (missing file, unknown extension, unreadable, truncated, empty or
malformed content, a shape other than (N, 3), non-finite coordinates, coordinates
beyond :data:`MAX_ABS_COORDINATE_M`) is a :class:`trainer.errors.CloudFileError` (a
:class:`~trainer.errors.DataError`) naming the file; CLIs turn it into a one-line
message and exit status 2.
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from trainer.errors import CloudFileError

log = logging.getLogger(__name__)

CLOUD_SUFFIXES = (".npy", ".ply", ".pcd")
MAX_ABS_COORDINATE_M = 100.0  # the D415 sees nothing beyond 10 m: larger values are not metres
_MAX_HEADER_BYTES = 64 * 1024

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def read_cloud(path: Path) -> NDArray[np.float64]:
    """The (N, 3) float64 cloud stored in ``path`` (metres, as stored, no filtering).

    Raises :class:`CloudFileError` unless the file holds at least one point, every
    point has three finite coordinates within +-:data:`MAX_ABS_COORDINATE_M`, and the
    file holds exactly what its header declares.
    """
    path = Path(path)
    if not path.exists():
        raise CloudFileError(path, f"cloud file {path} does not exist")
    if not path.is_file():
        raise CloudFileError(path, f"cloud file {path} is not a file")
    suffix = path.suffix.lower()
    if suffix not in CLOUD_SUFFIXES:
        raise CloudFileError(
            path, f"{path}: unknown cloud format {suffix!r} (use {', '.join(CLOUD_SUFFIXES)})"
        )
    try:
        size = path.stat().st_size
        if size == 0:
            raise CloudFileError(path, f"{path}: the file is empty")
        if suffix == ".npy":
            raw: NDArray[np.generic] = _read_npy(path)
        elif suffix == ".ply":
            raw = _read_ply(path, path.read_bytes())
        else:
            raw = _read_pcd(path, path.read_bytes())
    except OSError as exc:
        raise CloudFileError(path, f"{path}: cannot read: {exc.strerror or exc}") from exc
    return check_cloud(path, raw)


def check_cloud(path: Path, raw: object) -> NDArray[np.float64]:
    """``raw`` as an (N, 3) float64 cloud, or :class:`CloudFileError` naming ``path``."""
    try:
        pts = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise CloudFileError(path, f"{path}: not a numeric cloud ({exc})") from exc
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise CloudFileError(path, f"{path}: expected a cloud of shape (N, 3), got shape "
                             f"{pts.shape}")
    if pts.shape[0] == 0:
        raise CloudFileError(path, f"{path}: the cloud has no points")
    finite = np.isfinite(pts).all(axis=1)
    if not finite.all():
        raise CloudFileError(path, f"{path}: the cloud has non-finite coordinates "
                             f"({int((~finite).sum())} of {len(pts)} points)")
    reach = float(np.abs(pts).max())
    if reach > MAX_ABS_COORDINATE_M:
        raise CloudFileError(path, f"{path}: a coordinate of {reach:.3g} is absurd for a cloud "
                             f"in metres (limit +-{MAX_ABS_COORDINATE_M:g} m)")
    return pts


# ----------------------------------------------------------------------------- .npy
def _read_npy(path: Path) -> NDArray[np.generic]:
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        log.debug("np.load(%s) failed", path, exc_info=True)
        raise CloudFileError(path, f"{path}: not a readable .npy array ({exc})") from exc
    if not isinstance(arr, np.ndarray):  # an .npz archive saved under a .npy name
        arr.close()
        raise CloudFileError(path, f"{path}: holds an .npz archive, not one (N, 3) array")
    return arr


# ----------------------------------------------------------------------------- .ply
@dataclass(frozen=True)
class _PlyProperty:
    name: str
    dtype: str  # numpy type code without byte order
    is_list: bool


@dataclass(frozen=True)
class _PlyElement:
    name: str
    count: int
    properties: tuple[_PlyProperty, ...]


def _split_header(path: Path, data: bytes, end_marker: bytes, what: str) -> tuple[str, int]:
    """(header text, offset of the data) of a header ended by the line ``end_marker``."""
    at = data.find(end_marker, 0, _MAX_HEADER_BYTES)
    if at < 0:
        raise CloudFileError(path, f"{path}: cannot read a point cloud: no "
                             f"'{end_marker.decode()}' line in the {what} header")
    nl = data.find(b"\n", at)
    if nl < 0:
        raise CloudFileError(path, f"{path}: the file ends inside its {what} header")
    return data[:at].decode("ascii", errors="replace"), nl + 1


def _ply_header(path: Path, data: bytes) -> tuple[str, list[_PlyElement], int]:
    if not data.startswith(b"ply"):
        raise CloudFileError(path, f"{path}: cannot read a point cloud: not a PLY file (it "
                             f"starts with {data[:8]!r}, not 'ply')")
    text, body_at = _split_header(path, data, b"end_header", "PLY")
    fmt = ""
    elements: list[tuple[str, int, list[_PlyProperty]]] = []
    for n, line in enumerate(text.splitlines()[1:], 2):
        toks = line.split()
        if not toks or toks[0] in ("comment", "obj_info"):
            continue
        bad = CloudFileError(path, f"{path}: malformed PLY header line {n}: {line.strip()!r}")
        if toks[0] == "format" and len(toks) >= 2:
            fmt = toks[1]
        elif toks[0] == "element" and len(toks) == 3:
            try:
                count = int(toks[2])
            except ValueError:
                raise bad from None
            if count < 0:
                raise bad
            elements.append((toks[1], count, []))
        elif toks[0] == "property" and elements:
            if len(toks) == 5 and toks[1] == "list":
                if toks[2] not in _PLY_TYPES or toks[3] not in _PLY_TYPES:
                    raise bad
                elements[-1][2].append(_PlyProperty(toks[4], _PLY_TYPES[toks[3]], True))
            elif len(toks) == 3 and toks[1] in _PLY_TYPES:
                elements[-1][2].append(_PlyProperty(toks[2], _PLY_TYPES[toks[1]], False))
            else:
                raise bad
        else:
            raise bad
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise CloudFileError(path, f"{path}: cannot read a point cloud: PLY format {fmt!r} "
                             "(expected ascii or binary_little/big_endian)")
    return fmt, [_PlyElement(a, c, tuple(p)) for a, c, p in elements], body_at


def _read_ply(path: Path, data: bytes) -> NDArray[np.float64]:
    fmt, elements, body_at = _ply_header(path, data)
    names = [e.name for e in elements]
    if "vertex" not in names:
        raise CloudFileError(path, f"{path}: the PLY header declares no 'vertex' element")
    k = names.index("vertex")
    vertex = elements[k]
    props = [p.name for p in vertex.properties]
    if not {"x", "y", "z"} <= set(props):
        raise CloudFileError(path, f"{path}: the PLY vertices have no x, y, z properties "
                             f"(they have {', '.join(props) or 'none'})")
    if any(p.is_list for p in vertex.properties):
        raise CloudFileError(path, f"{path}: PLY vertices with list properties are not "
                             "supported")
    if vertex.count == 0:
        raise CloudFileError(path, f"{path}: the cloud has no points")
    body = data[body_at:]
    if fmt == "ascii":
        return _ply_ascii(path, body, elements[:k], vertex)
    order = "<" if fmt == "binary_little_endian" else ">"
    offset = 0
    for e in elements[:k]:
        if any(p.is_list for p in e.properties):
            raise CloudFileError(path, f"{path}: PLY element {e.name!r} with list properties "
                                 "before the vertices is not supported")
        offset += e.count * int(sum(np.dtype(p.dtype).itemsize for p in e.properties))
    dtype = np.dtype([(p.name, order + p.dtype) for p in vertex.properties])
    need = offset + vertex.count * dtype.itemsize
    if len(body) < need:
        held = max(0, (len(body) - offset) // dtype.itemsize)
        raise CloudFileError(path, f"{path}: truncated PLY: the header declares "
                             f"{vertex.count} vertices ({need} bytes of data), the file holds "
                             f"{len(body)} bytes after its header ({held} whole vertices)")
    arr = np.frombuffer(body, dtype=dtype, count=vertex.count, offset=offset)
    return np.column_stack([arr["x"], arr["y"], arr["z"]]).astype(np.float64)


def _ply_ascii(path: Path, body: bytes, before: list[_PlyElement],
               vertex: _PlyElement) -> NDArray[np.float64]:
    lines = [ln for ln in body.decode("ascii", errors="replace").splitlines() if ln.strip()]
    skip = sum(e.count for e in before)
    rows = lines[skip:skip + vertex.count]
    if len(rows) < vertex.count:
        raise CloudFileError(path, f"{path}: truncated PLY: the header declares "
                             f"{vertex.count} vertices, the file holds {len(rows)}")
    n_props = len(vertex.properties)
    order = [next(i for i, p in enumerate(vertex.properties) if p.name == a) for a in "xyz"]
    try:
        table = np.array([r.split() for r in rows], dtype=np.float64)
    except ValueError as exc:
        raise CloudFileError(path, f"{path}: malformed PLY vertex data ({exc})") from exc
    if table.ndim != 2 or table.shape[1] != n_props:
        raise CloudFileError(path, f"{path}: malformed PLY vertex data (expected {n_props} "
                             "values on every vertex line)")
    return table[:, order]


# ----------------------------------------------------------------------------- .pcd
_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4",
              ("I", 8): "i8", ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}


def _read_pcd(path: Path, data: bytes) -> NDArray[np.float64]:
    at = data.find(b"\nDATA ", 0, _MAX_HEADER_BYTES)
    if at < 0 and not data.startswith(b"DATA "):
        raise CloudFileError(path, f"{path}: cannot read a point cloud: not a PCD file (no "
                             "DATA line in its header)")
    nl = data.find(b"\n", at + 1)
    if nl < 0:
        raise CloudFileError(path, f"{path}: the file ends inside its PCD header")
    head: dict[str, list[str]] = {}
    for line in data[:nl].decode("ascii", errors="replace").splitlines():
        toks = line.split()
        if toks and not toks[0].startswith("#"):
            head[toks[0].upper()] = toks[1:]
    body = data[nl + 1:]
    try:
        fields = head["FIELDS"]
        sizes = [int(v) for v in head["SIZE"]]
        types = [t.upper() for t in head["TYPE"]]
        counts = [int(v) for v in head.get("COUNT", ["1"] * len(fields))]
        n_points = int(head["POINTS"][0]) if "POINTS" in head else (
            int(head["WIDTH"][0]) * int(head.get("HEIGHT", ["1"])[0]))
        kind = head["DATA"][0].lower()
    except (KeyError, IndexError, ValueError) as exc:
        raise CloudFileError(path, f"{path}: malformed PCD header ({exc!r})") from exc
    if not len(fields) == len(sizes) == len(types) == len(counts) or n_points < 0:
        raise CloudFileError(path, f"{path}: malformed PCD header (FIELDS, SIZE, TYPE and "
                             "COUNT disagree)")
    if not {"x", "y", "z"} <= set(fields):
        raise CloudFileError(path, f"{path}: the PCD has no x, y, z fields "
                             f"(it has {', '.join(fields)})")
    if n_points == 0:
        raise CloudFileError(path, f"{path}: the cloud has no points")
    try:
        codes = [_PCD_TYPES[(t, s)] for t, s in zip(types, sizes, strict=True)]
    except KeyError as exc:
        raise CloudFileError(path, f"{path}: unsupported PCD field type {exc}") from exc
    dtype = np.dtype([(f, "<" + c, (n,)) if n > 1 else (f, "<" + c)
                      for f, c, n in zip(fields, codes, counts, strict=True)])
    if kind == "ascii":
        rows = [ln for ln in body.decode("ascii", errors="replace").splitlines() if ln.strip()]
        if len(rows) < n_points:
            raise CloudFileError(path, f"{path}: truncated PCD: the header declares {n_points} "
                                 f"points, the file holds {len(rows)}")
        width = sum(counts)
        try:
            table = np.array([r.split() for r in rows[:n_points]], dtype=np.float64)
        except ValueError as exc:
            raise CloudFileError(path, f"{path}: malformed PCD point data ({exc})") from exc
        if table.ndim != 2 or table.shape[1] != width:
            raise CloudFileError(path, f"{path}: malformed PCD point data (expected {width} "
                                 "values on every line)")
        starts = np.cumsum([0, *counts[:-1]])
        return table[:, [int(starts[fields.index(a)]) for a in "xyz"]]
    need = n_points * dtype.itemsize
    if kind == "binary":
        if len(body) < need:
            raise CloudFileError(path, f"{path}: truncated PCD: the header declares {n_points} "
                                 f"points ({need} bytes), the file holds {len(body)} bytes "
                                 "after its header")
        arr = np.frombuffer(body, dtype=dtype, count=n_points)
        return np.column_stack([arr["x"], arr["y"], arr["z"]]).astype(np.float64)
    if kind == "binary_compressed":
        if len(body) < 8:
            raise CloudFileError(path, f"{path}: truncated PCD (no compressed data)")
        compressed, uncompressed = struct.unpack("<II", body[:8])
        if uncompressed != need or len(body) < 8 + compressed:
            raise CloudFileError(path, f"{path}: truncated or inconsistent PCD: the header "
                                 f"declares {n_points} points ({need} bytes), the compressed "
                                 f"block claims {uncompressed} bytes from {compressed}, and "
                                 f"{len(body) - 8} are present")
        return _read_open3d(path, n_points)
    raise CloudFileError(path, f"{path}: unknown PCD data kind {kind!r}")


def _read_open3d(path: Path, expected: int) -> NDArray[np.float64]:
    import open3d as o3d

    try:
        pcd = o3d.io.read_point_cloud(path)
    except (RuntimeError, ValueError, OSError) as exc:
        raise CloudFileError(path, f"{path}: cannot read a point cloud ({exc})") from exc
    pts = np.asarray(pcd.points, dtype=np.float64)
    if pts.shape[0] != expected:
        raise CloudFileError(path, f"{path}: cannot read a point cloud: read {pts.shape[0]} "
                             f"of the {expected} points its header declares")
    return pts
