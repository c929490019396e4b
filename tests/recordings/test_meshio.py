"""The ground-truth mesh attachment format: binary little-endian PLY."""

from __future__ import annotations

import io
from collections.abc import Callable

import numpy as np
import pytest
import trimesh

from recordings.errors import MeshFormatError, RecordingError
from recordings.meshio import (
    GROUND_TRUTH_ATTACHMENT,
    read_ground_truth,
    read_ply_mesh,
    write_ply_mesh,
)


def _tetra() -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1]], dtype=np.float32)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], dtype=np.int32)
    return v, f


def test_round_trip_is_exact_for_float32() -> None:
    v, f = _tetra()
    blob = write_ply_mesh(v, f, comments=["object test"])
    assert blob.startswith(b"ply\nformat binary_little_endian 1.0\ncomment object test\n")
    rv, rf = read_ply_mesh(blob)
    assert rv.dtype == np.float64 and rf.dtype == np.int64
    assert rv.shape == (4, 3) and rf.shape == (4, 3)
    np.testing.assert_array_equal(rv, v)
    np.testing.assert_array_equal(rf, f)
    assert len(blob) == len(blob.split(b"end_header\n")[0]) + 11 + 4 * 12 + 4 * 13


def test_trimesh_reads_it() -> None:
    v, f = _tetra()
    mesh = trimesh.load(io.BytesIO(write_ply_mesh(v, f)), file_type="ply", process=False)
    np.testing.assert_allclose(mesh.vertices, v)
    np.testing.assert_array_equal(mesh.faces, f)
    assert mesh.is_watertight and mesh.volume > 0


def test_reads_a_double_precision_ply_written_by_trimesh() -> None:
    box = trimesh.creation.box(extents=(0.05, 0.06, 0.07))
    blob = box.export(file_type="ply", encoding="binary")
    v, f = read_ply_mesh(blob)
    np.testing.assert_allclose(v, box.vertices)
    np.testing.assert_array_equal(f, box.faces)


def test_empty_mesh_round_trips() -> None:
    v, f = read_ply_mesh(write_ply_mesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=int)))
    assert v.shape == (0, 3) and f.shape == (0, 3)


@pytest.mark.parametrize(("mutate", "match"), [
    (lambda b: b"xyz" + b[3:], "not a PLY file"),
    (lambda b: b.replace(b"binary_little_endian", b"ascii"), "format must be"),
    (lambda b: b[:-5], "truncated"),
    (lambda b: b + b"\0", "PLY body holds"),
    (lambda b: b.replace(b"property float z\n", b"property float z\nproperty float w\n"),
     "exactly the scalar properties x, y, z"),
    (lambda b: b.replace(b"element face", b"element edge"), "'vertex' then 'face'"),
    (lambda b: b.replace(b"list uchar int", b"list uchar blob"), "one property 'list"),
])
def test_malformed_input_raises_a_recording_error(mutate: Callable[[bytes], bytes],
                                                  match: str) -> None:
    v, f = _tetra()
    with pytest.raises(MeshFormatError, match=match) as info:
        read_ply_mesh(mutate(write_ply_mesh(v, f)))
    assert isinstance(info.value, RecordingError)


def test_bad_indices_and_quads_are_refused() -> None:
    v, f = _tetra()
    blob = bytearray(write_ply_mesh(v, f))
    end = blob.index(b"end_header\n") + 11
    blob[end + 4 * 12 + 1] = 9  # the first face's first index -> 9
    with pytest.raises(MeshFormatError, match=r"outside 0\.\.3"):
        read_ply_mesh(bytes(blob))
    blob = bytearray(write_ply_mesh(v, f))
    blob[end + 4 * 12] = 4  # the first face claims 4 corners
    with pytest.raises(MeshFormatError, match="triangles"):
        read_ply_mesh(bytes(blob))
    with pytest.raises(MeshFormatError, match=r"0\.\.3"):
        write_ply_mesh(v, f + 1)
    with pytest.raises(MeshFormatError, match=r"\(V, 3\)"):
        write_ply_mesh(v[:, :2], f)
    with pytest.raises(MeshFormatError, match="line break"):
        write_ply_mesh(v, f, comments=["a\nb"])


def test_read_ground_truth_from_attachments() -> None:
    v, f = _tetra()
    assert read_ground_truth({"firmware_config/motors/rig.toml": b""}) is None
    got = read_ground_truth({GROUND_TRUTH_ATTACHMENT: write_ply_mesh(v, f)})
    assert got is not None
    np.testing.assert_array_equal(got[0], v)
