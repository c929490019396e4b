"""The PCD v0.7 reader: both encodings read alike, other fields are ignored, and every
malformed file fails with a message naming the file and what is wrong."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from recordings.errors import RecordingError
from recordings.pcd import PcdError, parse_pcd, pcd_bytes, read_pcd, write_pcd


def cloud(n: int = 50, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(-0.1, 0.1, (n, 3)).astype(np.float32)


def header(*, fields: str = "x y z", size: str = "4 4 4", type_: str = "F F F",
           count: str | None = "1 1 1", points: int = 2, data: str = "ascii",
           version: str = "0.7") -> str:
    lines = [f"VERSION {version}", f"FIELDS {fields}", f"SIZE {size}", f"TYPE {type_}"]
    if count is not None:
        lines.append(f"COUNT {count}")
    lines += [f"WIDTH {points}", "HEIGHT 1", "VIEWPOINT 0 0 0 1 0 0 0", f"POINTS {points}",
              f"DATA {data}"]
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("encoding", ["ascii", "binary"])
def test_round_trip_is_exact(tmp_path: Path, encoding: str) -> None:
    pts = cloud()
    c = read_pcd(write_pcd(tmp_path / "a.pcd", pts, encoding))
    assert c.points_m.dtype == np.float32 and c.points_m.shape == (50, 3)
    assert np.array_equal(c.points_m, pts)
    assert c.header.data == encoding and c.header.points == 50 and c.header.width == 50
    assert c.source == str(tmp_path / "a.pcd")


def test_ascii_and_binary_of_the_same_cloud_read_identically() -> None:
    pts = cloud(200)
    a = parse_pcd(pcd_bytes(pts, "ascii")).points_m
    b = parse_pcd(pcd_bytes(pts, "binary")).points_m
    assert a.tobytes() == b.tobytes()


def test_pcl_style_ascii_with_comments_extra_fields_and_no_count() -> None:
    text = ("# .PCD v.7 - Point Cloud Data file format\n"
            + header(fields="x y z rgb", size="4 4 4 4", type_="F F F U", count=None,
                     version=".7")
            + "0.01 0.02 0.5 4278190080\n\n-0.03 0.04 0.6 255\n")
    c = parse_pcd(text.encode(), "v.pcd")
    assert c.header.fields == ("x", "y", "z", "rgb") and c.header.counts == (1, 1, 1, 1)
    assert np.allclose(c.points_m, [[0.01, 0.02, 0.5], [-0.03, 0.04, 0.6]])


def test_binary_with_padding_multi_count_field_and_float64_xyz() -> None:
    head = header(fields="normal x _ y z", size="4 8 1 8 8", type_="F F U F F",
                  count="3 1 2 1 1", data="binary")
    rec = struct.Struct("<3fd2Bdd")
    body = rec.pack(1, 2, 3, 0.1, 0, 0, 0.2, 0.3) + rec.pack(4, 5, 6, -0.1, 9, 9, -0.2, -0.3)
    c = parse_pcd(head.encode() + body, "n.pcd")
    assert c.header.record_bytes == rec.size
    assert np.allclose(c.points_m, [[0.1, 0.2, 0.3], [-0.1, -0.2, -0.3]])


def test_empty_cloud_is_read() -> None:
    c = parse_pcd(pcd_bytes(np.zeros((0, 3)), "binary"))
    assert c.n_points == 0 and c.points_m.shape == (0, 3)


BAD_ASCII = [
    # (header kwargs, data, words the message must contain)
    ({"points": 3}, "0 0 0\n1 1 1\n", ["truncated", "POINTS 3"]),
    ({}, "0 0 0\n1 1 1\n2 2 2\n", ["3 point lines", "POINTS 2", "line 13"]),
    ({}, "0 0 0\n1 1\n", ["line 12 has 2 value(s)", "need 3"]),
    ({}, "0 0 0\n1 abc 1\n", ["line 12", "'abc' is not a number"]),
    ({}, "0 0 0\nnan 1 1\n", ["non-finite", "1 of 2"]),
    ({}, "0 0 0\n1 inf 1\n", ["non-finite"]),
    ({"type_": "F F I"}, "0 0 0\n1 1 1\n", ["field 'z'", "must be one F"]),
    ({"fields": "x y w"}, "0 0 0\n1 1 1\n", ["no field 'z'"]),
    ({"type_": "F F Q"}, "0 0 0\n1 1 1\n", ["TYPE 'Q'"]),
    ({"size": "4 4 3"}, "0 0 0\n1 1 1\n", ["SIZE 3", "allowed: 4, 8"]),
    ({"size": "4 4"}, "0 0 0\n1 1 1\n", ["SIZE has 2 value(s) for 3 field(s)"]),
    ({"fields": "x y x"}, "0 0 0\n1 1 1\n", ["named twice"]),
    ({"fields": "x y z-1"}, "0 0 0\n1 1 1\n", ["bad field name 'z-1'"]),
    ({"version": "0.5"}, "0 0 0\n1 1 1\n", ["VERSION '0.5'"]),
    ({"data": "binary_compressed"}, "", ["binary_compressed is not supported"]),
    ({"data": "text"}, "", ["unknown DATA encoding 'text'"]),
]


@pytest.mark.parametrize(("kw", "data", "words"), BAD_ASCII)
def test_malformed_ascii_files_fail_naming_file_and_fault(
    kw: dict[str, object], data: str, words: list[str]
) -> None:
    blob = (header(**kw) + data).encode()  # type: ignore[arg-type]
    with pytest.raises(PcdError) as err:
        parse_pcd(blob, "bad/12_3.pcd")
    msg = str(err.value)
    assert msg.startswith("bad/12_3.pcd: ")
    for w in words:
        assert w in msg, msg
    assert isinstance(err.value, RecordingError)


def test_malformed_headers() -> None:
    good = header()
    cases = [
        (good.replace("WIDTH 2", "WIDTH 3"), "POINTS 2 != WIDTH 3 x HEIGHT 1"),
        (good.replace("POINTS 2\n", ""), "missing POINTS"),
        (good.replace("DATA ascii\n", ""), "no DATA line"),
        (good.replace("VERSION 0.7\nFIELDS x y z", "FIELDS x y z\nVERSION 0.7"),
         "VERSION after FIELDS"),
        (good.replace("HEIGHT 1", "HEIGHT 1\nHEIGHT 1"), "HEIGHT given twice"),
        (good.replace("HEIGHT 1", "COLOR 1"), "unknown keyword 'COLOR'"),
        (good.replace("WIDTH 2", "WIDTH two"), "WIDTH value 'two'"),
        (good.replace("VIEWPOINT 0 0 0 1 0 0 0", "VIEWPOINT 0 0 0 1"), "VIEWPOINT needs 7"),
        (good.replace("VIEWPOINT 0 0 0 1 0 0 0", "VIEWPOINT 0 0 0 1 0 0 nan"),
         "VIEWPOINT needs 7 finite"),
    ]
    for text, words in cases:
        with pytest.raises(PcdError, match="h.pcd: .*" + words.replace("(", r"\(")
                           .replace(")", r"\)")):
            parse_pcd((text + "0 0 0\n1 1 1\n").encode(), "h.pcd")


def test_not_a_pcd_file() -> None:
    with pytest.raises(PcdError, match=r"x\.pcd: header line 1 is not ASCII"):
        parse_pcd(b"\x89PNG\r\n\x1a\n\xff\xfe" + bytes(100), "x.pcd")
    with pytest.raises(PcdError, match="unknown keyword 'PLY'"):
        parse_pcd(b"ply\nformat ascii 1.0\n", "x.pcd")
    with pytest.raises(PcdError, match="no DATA line"):
        parse_pcd(b"", "x.pcd")


def test_binary_truncated_extra_and_non_finite() -> None:
    pts = cloud(10)
    blob = pcd_bytes(pts, "binary")
    with pytest.raises(PcdError, match=r"t\.pcd: truncated: 114 data byte\(s\) hold 9 whole"):
        parse_pcd(blob[:-6], "t.pcd")
    with pytest.raises(PcdError, match=r"4 byte\(s\) after the last of POINTS 10"):
        parse_pcd(blob + b"\0\0\0\0", "t.pcd")
    bad = pts.copy()
    bad[7, 1] = np.inf
    with pytest.raises(PcdError, match=r"1 of 10 point\(s\) have non-finite .*point 7"):
        parse_pcd(pcd_bytes(bad, "binary"), "t.pcd")
    # the header claims more points than the file holds
    more = blob.replace(b"WIDTH 10", b"WIDTH 12").replace(b"POINTS 10", b"POINTS 12")
    with pytest.raises(PcdError, match="claims more points"):
        parse_pcd(more, "t.pcd")


def test_float64_beyond_float32_range_is_refused() -> None:
    head = header(size="8 8 8", data="binary", points=1)
    with pytest.raises(PcdError, match="float32 range"):
        parse_pcd(head.encode() + struct.pack("<3d", 1e300, 0, 0), "f.pcd")


def test_packed_rgb_is_not_checked_only_xyz_must_be_finite() -> None:
    # PCL's XYZRGBA packs colour into a float whose bits (alpha 0xFF) are a NaN
    head = header(fields="x y z rgb", size="4 4 4 4", type_="F F F F", count="1 1 1 1",
                  data="binary", points=1)
    body = struct.pack("<3f", 0.01, 0.02, 0.5) + bytes.fromhex("102030ff")
    c = parse_pcd(head.encode() + body, "rgb.pcd")
    assert np.allclose(c.points_m, [[0.01, 0.02, 0.5]])
