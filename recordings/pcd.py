"""A strict reader (and a small writer) of PCD v0.7 point-cloud files.

Written from the format's specification (the Point Cloud Library's "The PCD (Point
Cloud Data) file format"): a text header of one keyword per line, in this order,

    VERSION 0.7           (also written ".7")
    FIELDS x y z ...      field names ("_" marks padding)
    SIZE 4 4 4 ...        bytes per element: 1, 2, 4 or 8
    TYPE F F F ...        I signed, U unsigned integer, F floating point
    COUNT 1 1 1 ...       elements per field (optional, default 1 each)
    WIDTH n               points per row (the point count of an unorganized cloud)
    HEIGHT 1              rows (1: unorganized)
    VIEWPOINT tx ty tz qw qx qy qz   (optional, default 0 0 0 1 0 0 0)
    POINTS n              = WIDTH * HEIGHT
    DATA ascii|binary|binary_compressed

then the data: ``ascii``, one point per line with every field's elements as numbers;
``binary``, ``POINTS`` packed records (little endian, fields in header order). Lines
starting with ``#`` are comments. ``binary_compressed`` (LZF-compressed, field-major) is
refused with a message naming the file.

The reader fails loudly: a malformed header (missing, repeated, unknown or out-of-order
keyword, a SIZE/TYPE/COUNT list of another length than FIELDS, a size a type cannot
have, POINTS != WIDTH * HEIGHT), a data section that holds fewer (truncated) or more
points than the header claims, a line with the wrong number of values, a value that is
not a number, coordinates that are not floating point, and non-finite coordinates (the
NaN of PCL's organized clouds) all raise :class:`PcdError` naming the file and what is
wrong. Only ``x``, ``y`` and ``z`` are returned; other fields are checked and ignored.
"""

from __future__ import annotations

import io
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from recordings.errors import RecordingError

ENCODINGS = ("ascii", "binary")
"""Data encodings this module reads and writes (``binary_compressed`` is refused)."""

MAX_HEADER_BYTES = 64 * 1024
MAX_POINTS = 50_000_000  # a D415 frame has < 1M; guards against absurd headers

_KEYWORDS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT",
             "POINTS", "DATA")
_REQUIRED = ("VERSION", "FIELDS", "SIZE", "TYPE", "WIDTH", "HEIGHT", "POINTS", "DATA")
_VERSIONS = ("0.7", ".7")
_TYPE_SIZES = {"F": (4, 8), "I": (1, 2, 4, 8), "U": (1, 2, 4, 8)}
_NUMPY_KIND = {"F": "f", "I": "i", "U": "u"}
_FIELD_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_DEFAULT_VIEWPOINT: tuple[float, ...] = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)


class PcdError(RecordingError):
    """A PCD file is malformed or uses an unsupported feature (the message names it)."""


@dataclass(frozen=True)
class PcdHeader:
    """The parsed header of a PCD file."""

    version: str
    fields: tuple[str, ...]
    sizes: tuple[int, ...]  # bytes per element
    types: tuple[str, ...]  # "F", "I" or "U"
    counts: tuple[int, ...]  # elements per field
    width: int
    height: int
    viewpoint: tuple[float, ...]  # tx ty tz qw qx qy qz
    points: int
    data: str  # "ascii", "binary" or "binary_compressed"
    data_offset: int  # byte offset of the data section in the file

    @property
    def record_bytes(self) -> int:
        """Bytes per point in the binary encoding."""
        return sum(s * c for s, c in zip(self.sizes, self.counts, strict=True))

    @property
    def values_per_point(self) -> int:
        """Numbers per line in the ascii encoding."""
        return sum(self.counts)


@dataclass(frozen=True)
class PcdCloud:
    """What :func:`read_pcd` returns: the header and the XYZ points."""

    source: str  # the file it was read from
    header: PcdHeader
    points_m: NDArray[np.float32]  # (N, 3) x, y, z as stored (PCL's unit: metres)

    @property
    def n_points(self) -> int:
        return int(self.points_m.shape[0])


# --------------------------------------------------------------------------- header
def _ints(source: str, key: str, values: list[str], *, minimum: int) -> tuple[int, ...]:
    out: list[int] = []
    for v in values:
        try:
            n = int(v)
        except ValueError:
            raise PcdError(f"{source}: {key} value {v!r} is not an integer") from None
        if n < minimum:
            raise PcdError(f"{source}: {key} value {n} is below {minimum}")
        out.append(n)
    return tuple(out)


def _one_int(source: str, key: str, values: list[str], *, minimum: int) -> int:
    if len(values) != 1:
        raise PcdError(f"{source}: {key} needs one value, got {len(values)}")
    return _ints(source, key, values, minimum=minimum)[0]


def parse_header(blob: bytes, source: str) -> PcdHeader:
    """Parse the header at the start of ``blob``; ``source`` names the file in errors."""
    seen: dict[str, list[str]] = {}
    pos = 0
    last_rank = -1
    version = ""
    data_offset = -1
    while pos < len(blob):
        if pos > MAX_HEADER_BYTES:
            raise PcdError(f"{source}: no DATA line in the first {MAX_HEADER_BYTES} bytes "
                           "(not a PCD file, or a damaged header)")
        end = blob.find(b"\n", pos)
        if end < 0:
            end = len(blob)
        raw = blob[pos:end]
        line_no = blob.count(b"\n", 0, pos) + 1
        pos = end + 1
        try:
            line = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            raise PcdError(f"{source}: header line {line_no} is not ASCII text "
                           "(not a PCD file, or a damaged header)") from None
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        key = key.upper()
        if key not in _KEYWORDS and re.match(r"^[-+.0-9]", key):
            raise PcdError(f"{source}: malformed PCD header (no DATA line before line "
                           f"{line_no}, which looks like point data)")
        if key not in _KEYWORDS:
            raise PcdError(f"{source}: header line {line_no}: unknown keyword {key!r} "
                           f"(a PCD v0.7 header has {' '.join(_KEYWORDS)})")
        if key in seen:
            raise PcdError(f"{source}: header line {line_no}: {key} given twice")
        rank = _KEYWORDS.index(key)
        if rank < last_rank:
            raise PcdError(f"{source}: header line {line_no}: {key} after "
                           f"{_KEYWORDS[last_rank]} (the PCD header's order is "
                           f"{' '.join(_KEYWORDS)})")
        last_rank = rank
        seen[key] = values
        if key == "VERSION":
            version = " ".join(values)
        if key == "DATA":
            data_offset = min(pos, len(blob))
            break
    missing = [k for k in _REQUIRED if k not in seen]
    if missing:
        what = "no DATA line: truncated header or not a PCD file" if "DATA" in missing \
            else "missing " + ", ".join(missing)
        raise PcdError(f"{source}: malformed PCD header ({what})")
    if version not in _VERSIONS:
        raise PcdError(f"{source}: PCD VERSION {version!r} is not supported (this reader "
                       "reads v0.7)")
    fields = tuple(seen["FIELDS"])
    if not fields:
        raise PcdError(f"{source}: FIELDS lists no field")
    for f in fields:
        if not _FIELD_RE.match(f):
            raise PcdError(f"{source}: bad field name {f!r} in FIELDS")
    named = [f for f in fields if f != "_"]
    if len(set(named)) != len(named):
        raise PcdError(f"{source}: a field is named twice in FIELDS {' '.join(fields)}")
    n = len(fields)
    sizes = _ints(source, "SIZE", seen["SIZE"], minimum=1)
    types = tuple(t.upper() for t in seen["TYPE"])
    counts = _ints(source, "COUNT", seen["COUNT"], minimum=1) if "COUNT" in seen \
        else (1,) * n
    for key, got in (("SIZE", len(sizes)), ("TYPE", len(types)), ("COUNT", len(counts))):
        if got != n:
            raise PcdError(f"{source}: {key} has {got} value(s) for {n} field(s) "
                           f"({' '.join(fields)})")
    for f, s, t in zip(fields, sizes, types, strict=True):
        if t not in _TYPE_SIZES:
            raise PcdError(f"{source}: field {f!r} has TYPE {t!r} (PCD types are I, U, F)")
        if s not in _TYPE_SIZES[t]:
            raise PcdError(f"{source}: field {f!r} has TYPE {t} with SIZE {s} (allowed: "
                           f"{', '.join(map(str, _TYPE_SIZES[t]))})")
    width = _one_int(source, "WIDTH", seen["WIDTH"], minimum=0)
    height = _one_int(source, "HEIGHT", seen["HEIGHT"], minimum=1)
    points = _one_int(source, "POINTS", seen["POINTS"], minimum=0)
    if points != width * height:
        raise PcdError(f"{source}: POINTS {points} != WIDTH {width} x HEIGHT {height}")
    if points > MAX_POINTS:
        raise PcdError(f"{source}: POINTS {points} is more than this reader accepts "
                       f"({MAX_POINTS})")
    viewpoint = _DEFAULT_VIEWPOINT
    if "VIEWPOINT" in seen:
        try:
            viewpoint = tuple(float(v) for v in seen["VIEWPOINT"])
        except ValueError:
            raise PcdError(f"{source}: VIEWPOINT holds a value that is not a number") from None
        if len(viewpoint) != 7 or not all(math.isfinite(v) for v in viewpoint):
            raise PcdError(f"{source}: VIEWPOINT needs 7 finite numbers (tx ty tz qw qx qy "
                           f"qz), got {' '.join(seen['VIEWPOINT'])}")
    data_values = seen["DATA"]
    if len(data_values) != 1:
        raise PcdError(f"{source}: DATA needs one value (ascii, binary or binary_compressed)")
    data = data_values[0].lower()
    if data == "binary_compressed":
        raise PcdError(f"{source}: DATA binary_compressed is not supported; convert the "
                       "file to ascii or binary first (e.g. PCL's pcl_convert_pcd_ascii_binary "
                       "IN OUT 1, or open3d read/write with compressed=False)")
    if data not in ENCODINGS:
        raise PcdError(f"{source}: unknown DATA encoding {data_values[0]!r} (PCD has ascii, "
                       "binary, binary_compressed)")
    for axis in ("x", "y", "z"):
        if axis not in fields:
            raise PcdError(f"{source}: no field {axis!r} in FIELDS {' '.join(fields)} "
                           "(an XYZ point cloud is needed)")
        i = fields.index(axis)
        if types[i] != "F" or counts[i] != 1:
            raise PcdError(f"{source}: field {axis!r} is TYPE {types[i]} SIZE {sizes[i]} "
                           f"COUNT {counts[i]}; coordinates must be one F (float) value")
    return PcdHeader(version=version, fields=fields, sizes=sizes, types=types, counts=counts,
                     width=width, height=height, viewpoint=viewpoint, points=points,
                     data=data, data_offset=data_offset)


# --------------------------------------------------------------------------- data
def _columns(header: PcdHeader) -> dict[str, int]:
    """Column of x, y, z among the values of one point (ascii order)."""
    cols: dict[str, int] = {}
    at = 0
    for f, c in zip(header.fields, header.counts, strict=True):
        if f in ("x", "y", "z"):
            cols[f] = at
        at += c
    return cols


def _ascii_points(header: PcdHeader, body: bytes, source: str,
                  first_line: int) -> NDArray[np.float64]:
    """Every value of every point, (POINTS, values_per_point); ``first_line`` is the
    file's line number of the data's first line (for messages)."""
    try:
        text = body.decode("ascii")
    except UnicodeDecodeError as exc:
        raise PcdError(f"{source}: ascii data holds a non-ASCII byte at data offset "
                       f"{exc.start}") from None
    k = header.values_per_point
    if header.points:  # fast path (numpy's C parser); any doubt: the checks below say why
        try:
            fast = np.loadtxt(io.StringIO(text), dtype=np.float64, ndmin=2, comments=None)
        except ValueError:
            pass
        else:
            if fast.shape == (header.points, k):
                return fast
    lines = [(i, ln) for i, ln in enumerate(text.splitlines(), start=first_line)
             if ln.strip()]
    if len(lines) < header.points:
        raise PcdError(f"{source}: truncated: {len(lines)} point line(s) but POINTS "
                       f"{header.points} (the header claims more points than the file holds)")
    if len(lines) > header.points:
        first_extra = lines[header.points][0]
        raise PcdError(f"{source}: {len(lines)} point lines but POINTS {header.points} "
                       f"(extra data from line {first_extra})")
    rows: list[list[str]] = []
    for line_no, ln in lines:
        parts = ln.split()
        if len(parts) != k:
            raise PcdError(f"{source}: line {line_no} has {len(parts)} value(s), the header's "
                           f"fields need {k}")
        rows.append(parts)
    if not rows:
        return np.zeros((0, k), np.float64)
    try:
        values = np.array(rows, dtype=np.float64)
    except ValueError:
        for line_no, ln in lines:
            for v in ln.split():
                try:
                    float(v)
                except ValueError:
                    raise PcdError(f"{source}: line {line_no}: {v!r} is not a number") \
                        from None
        raise
    return values


def _binary_points(header: PcdHeader, body: bytes, source: str) -> NDArray[np.float64]:
    need = header.points * header.record_bytes
    if len(body) < need:
        whole = len(body) // header.record_bytes
        raise PcdError(f"{source}: truncated: {len(body)} data byte(s) hold {whole} whole "
                       f"point(s) but POINTS {header.points} needs {need} bytes (the header "
                       "claims more points than the file holds)")
    if len(body) > need:
        raise PcdError(f"{source}: {len(body) - need} byte(s) after the last of POINTS "
                       f"{header.points} points (the header claims fewer points than the "
                       "file holds, or the file is damaged)")
    names: list[str] = []
    formats: list[str] = []
    for i, (f, s, t, c) in enumerate(zip(header.fields, header.sizes, header.types,
                                         header.counts, strict=True)):
        names.append(f if f != "_" else f"_pad{i}")
        base = f"<{_NUMPY_KIND[t]}{s}"
        formats.append(base if c == 1 else f"({c},){base}")
    dtype = np.dtype({"names": names, "formats": formats})
    assert dtype.itemsize == header.record_bytes
    rec = np.frombuffer(body, dtype=dtype, count=header.points)
    return np.stack([rec[a].astype(np.float64) for a in ("x", "y", "z")], axis=1) \
        if header.points else np.zeros((0, 3), np.float64)


def parse_pcd(blob: bytes, source: str = "<bytes>") -> PcdCloud:
    """Parse a whole PCD file held in ``blob`` (see the module docstring)."""
    header = parse_header(blob, source)
    body = blob[header.data_offset:]
    if header.data == "ascii":
        first_line = blob.count(b"\n", 0, header.data_offset) + 1
        values = _ascii_points(header, body, source, first_line)
        cols = _columns(header)
        xyz = values[:, [cols["x"], cols["y"], cols["z"]]] if len(values) \
            else np.zeros((0, 3), np.float64)
    else:
        xyz = _binary_points(header, body, source)
    finite = np.isfinite(xyz).all(axis=1)
    if not finite.all():
        bad = np.flatnonzero(~finite)
        raise PcdError(f"{source}: {len(bad)} of {len(xyz)} point(s) have non-finite "
                       f"coordinates (first: point {int(bad[0])}, {xyz[bad[0]].tolist()})")
    if len(xyz) and float(np.abs(xyz).max()) > float(np.finfo(np.float32).max):
        raise PcdError(f"{source}: coordinates beyond the float32 range")
    pts = xyz.astype(np.float32)
    return PcdCloud(source=source, header=header, points_m=pts)


def read_pcd(path: Path) -> PcdCloud:
    """Read ``path`` (ascii or binary PCD v0.7): :class:`PcdError` if it is malformed,
    OSError if it cannot be read."""
    p = Path(path)
    return parse_pcd(p.read_bytes(), str(p))


# --------------------------------------------------------------------------- writing
def pcd_bytes(points_m: NDArray[np.floating], encoding: str = "ascii", *,
              viewpoint: tuple[float, ...] = _DEFAULT_VIEWPOINT) -> bytes:
    """An XYZ float32 PCD v0.7 file (``encoding`` ascii or binary) of an (N, 3) array."""
    if encoding not in ENCODINGS:
        raise ValueError(f"unknown PCD encoding {encoding!r}; choose one of {ENCODINGS}")
    pts = np.ascontiguousarray(np.asarray(points_m, dtype=np.float32).reshape(-1, 3))
    n = len(pts)
    head = (
        "# .PCD v0.7 - Point Cloud Data file format\n"
        "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
        f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT {' '.join(f'{v:g}' for v in viewpoint)}\n"
        f"POINTS {n}\nDATA {encoding}\n"
    ).encode("ascii")
    if encoding == "binary":
        return head + pts.astype("<f4").tobytes()
    # repr of a float32 round-trips exactly through float64 parsing and back
    body = "".join(f"{float(x)!r} {float(y)!r} {float(z)!r}\n" for x, y, z in pts.tolist())
    return head + body.encode("ascii")


def write_pcd(path: Path, points_m: NDArray[np.floating], encoding: str = "ascii") -> Path:
    """Write ``points_m`` as an XYZ PCD file (see :func:`pcd_bytes`); returns ``path``."""
    p = Path(path)
    p.write_bytes(pcd_bytes(points_m, encoding))
    return p
