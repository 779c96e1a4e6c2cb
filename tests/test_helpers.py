"""The shared helpers: atomic output, the cage's cached rest-shape quantities, mesh normals
and incidences, and the words of messages."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import tolerances as tol
from cages import CAGES_3D, POLYGONS_2D
from numpy.testing import assert_allclose

import usd_somigliana as us
from usd_somigliana.geometry.mesh import (
    normal_solid_angles,
    polygon_topology,
    vertex_face_average,
    vertex_normals,
)
from usd_somigliana.util.atomic import atomic_output, write_atomically
from usd_somigliana.util.text import join_words, plural

# --- atomic output -----------------------------------------------------------------------

def test_atomic_output_replaces_the_target_only_when_complete(tmp_path):
    target = tmp_path / "out.usda"
    target.write_text("old")
    with atomic_output(target) as temp:
        assert os.path.dirname(temp) == str(tmp_path) and temp.endswith(".usda")
        assert target.read_text() == "old"              # untouched while writing
        with open(temp, "w") as fh:
            fh.write("new")
    assert target.read_text() == "new" and sorted(tmp_path.iterdir()) == [target]
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask


@pytest.mark.parametrize("error", [ValueError("bad"), KeyboardInterrupt()])
def test_atomic_output_leaves_nothing_behind_on_failure(tmp_path, error):
    target = tmp_path / "out.png"
    target.write_text("old")
    with pytest.raises(type(error)), atomic_output(target) as temp:
        with open(temp, "w") as fh:
            fh.write("half")
        raise error
    assert target.read_text() == "old" and sorted(tmp_path.iterdir()) == [target]


def test_write_atomically_creates_the_folder(tmp_path):
    target = tmp_path / "a" / "b" / "note.txt"
    write_atomically(target, lambda temp: Path(temp).write_text("x"))
    assert target.read_text() == "x" and len(list(target.parent.iterdir())) == 1


# --- cached rest-shape quantities of the cage ----------------------------------------------

def test_rest_shape_quantities_are_cached_properties_of_the_cage():
    v, f = CAGES_3D["icosphere"]()
    cage = us.validate_cage(v, f)
    assert cage.rest_frame_inverse is cage.rest_frame_inverse      # computed once
    assert cage.vertex_face_average is cage.vertex_face_average
    E1, E2 = v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
    frame = np.stack([E1, E2, cage.normals], axis=-1)
    assert_allclose(frame @ cage.rest_frame_inverse, np.broadcast_to(np.eye(3), frame.shape),
                    atol=tol.IDENTITY_RTOL)
    rows = np.asarray(cage.vertex_face_average.sum(axis=1)).ravel()
    assert_allclose(rows, 1.0, rtol=tol.IDENTITY_RTOL)
    # A convex closed surface: every vertex-normal triangle is a small positive solid angle,
    # and they are what normal_solid_angles gives for the rest points.
    assert np.all(cage.rest_normal_angles > 0.0)
    assert_allclose(cage.rest_normal_angles,
                    normal_solid_angles(f, cage.vertex_face_measures, v[None])[0], rtol=0)


def test_polygon_caches_its_edge_averages():
    poly = us.validate_polygon(POLYGONS_2D["square"]())
    assert poly.vertex_face_average is poly.vertex_face_average
    # Each vertex normal of the square lies along its diagonal, so the two endpoint normals
    # of an edge are 90 degrees apart.
    assert_allclose(np.abs(poly.rest_normal_angles), np.pi / 2, rtol=tol.IDENTITY_RTOL)


# --- mesh normals and incidences --------------------------------------------------------

def test_vertex_normals_of_a_cube_point_along_the_diagonals():
    v, _ = CAGES_3D["cube"]()
    quads = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4],
                      [1, 5, 7, 3]])
    topo = polygon_topology(np.full(6, 4), quads, 8)
    normals = vertex_normals(v, topo)
    expect = (v - 0.5) / np.linalg.norm(v - 0.5, axis=1)[:, None]
    assert_allclose(normals, expect, atol=tol.IDENTITY_RTOL)
    # Left-handed winding flips them; a hole face stops counting.
    flipped = vertex_normals(v, polygon_topology(np.full(6, 4), quads, 8, left_handed=True))
    assert_allclose(flipped, -expect, atol=tol.IDENTITY_RTOL)
    holed = vertex_normals(v, polygon_topology(np.full(6, 4), quads, 8, holes=[0, 99]))
    assert not np.allclose(holed[0], expect[0])


@pytest.mark.parametrize("counts, indices, match", [
    ([], [], "no faces"), ([3, 2], [0, 1, 2, 0, 1], "fewer than 3"),
    ([3], [0, 1], "do not match"), ([3], [0, 1, 9], "index point 9")])
def test_polygon_topology_says_why_it_cannot_be_used(counts, indices, match):
    with pytest.raises(ValueError, match=match):
        polygon_topology(counts, indices, 4)


def test_vertex_face_average_is_the_weighted_mean_over_the_faces_around_a_vertex():
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    W = vertex_face_average(faces, np.array([1.0, 3.0]), 4)
    assert_allclose(W.toarray(), [[0.25, 0.75], [1, 0], [0.25, 0.75], [0, 1]])


# --- words -------------------------------------------------------------------------------

def test_plural_and_join_words():
    assert plural(1, "frame") == "1 frame" and plural(0, "frame") == "0 frames"
    assert plural(2, "somigliana:* property") == "2 somigliana:* properties"
    assert plural(3, "key") == "3 keys" and plural(2, "time sample") == "2 time samples"
    assert join_words(["a"]) == "a" and join_words(["a", "b", "c"]) == "a, b and c"


def test_the_stale_sweep_removes_usd_save_temporaries_of_a_killed_writer(tmp_path):
    """A writer killed while USD saved its temporary leaves ours and USD's own (ours with
    6 random characters in place of the extension); the next writer removes both, and
    nothing of another output's."""
    from usd_somigliana.util.atomic import remove_stale

    target = tmp_path / "farm.25-48.usdc"
    left = [tmp_path / ".farm.25-48.tmp-40a04639.usdc",
            tmp_path / ".farm.25-48.tmp-40a04639.UXzFDh"]
    other = [tmp_path / ".farm.1-24.tmp-0badf00d.Ab12Cd", tmp_path / "farm.25-48.usda",
             tmp_path / ".farm.25-48.tmp-notours.UXzFDh"]
    for p in left + other:
        p.write_text("x")
    assert remove_stale(target)
    assert not any(p.exists() for p in left)
    assert all(p.exists() for p in other)
    with atomic_output(target) as temp:
        Path(temp).write_text("done")
    assert target.read_text() == "done"


def test_populated_arrays_are_plain_writable_arrays_that_free_their_mapping():
    """populated_empty gives a C-contiguous writable array of the shape and dtype asked for,
    mapped in when large (on Linux), usable as any array, and a small one from np.empty."""
    import gc
    import weakref

    from usd_somigliana.util.memory import POPULATE_BYTES, populated_empty

    rows = POPULATE_BYTES // (8 * 1000) + 1
    big = populated_empty((rows, 1000), np.float32)
    assert big.shape == (rows, 1000) and big.dtype == np.float32
    assert big.flags.c_contiguous and big.flags.writeable
    big[:] = 2.5
    big[-1, -1] = 7.0
    assert float(big.sum(dtype=np.float64)) == 2.5 * (big.size - 1) + 7.0
    small = populated_empty((3, 4))
    assert small.shape == (3, 4) and small.dtype == np.float64 and small.base is None
    root = big
    while isinstance(root, np.ndarray) and root.base is not None:
        root = root.base
    if not isinstance(root, np.ndarray):         # mapped (Linux): the mapping goes with it
        ref = weakref.ref(root)
        del big, root
        gc.collect()
        assert ref() is None


@pytest.mark.skipif(not Path("/proc/self/statm").exists(), reason="needs Linux's /proc")
@pytest.mark.parametrize("path", ["huge pages", "small pages", "one write per page"])
def test_populated_arrays_are_mapped_in_before_they_are_written(monkeypatch, path):
    """A large populated_empty array is resident as it is returned, whether its chunks come in
    huge pages, fall back to small ones after a slow chunk, or (kernels without
    MADV_POPULATE_WRITE) are written one page at a time."""
    import mmap

    from usd_somigliana.util import memory

    if path == "small pages":
        monkeypatch.setattr(memory, "SMALL_PAGE_SECONDS", 0.0)     # every chunk is slow
    if path == "one write per page":
        monkeypatch.setattr(memory, "MADV_POPULATE_WRITE", -1)     # refused: EINVAL

    def resident() -> int:
        return int(Path("/proc/self/statm").read_text().split()[1]) * mmap.PAGESIZE

    before = resident()
    big = memory.populated_empty((memory.POPULATE_BYTES + memory.POPULATE_CHUNK // 2,),
                                 np.uint8)
    assert resident() - before >= 0.95 * big.nbytes
    assert not big.any()
