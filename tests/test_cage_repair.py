"""Cage repair: open cages closed by filling their boundary loops, refusals with the reason,
and the command line end to end (the repaired cage binds)."""

from __future__ import annotations

import numpy as np
import pytest
from cages import cube, icosphere
from helpers import one_error_line
from pxr import Usd, UsdGeom, Vt

import usd_somigliana as us
from usd_somigliana.geometry.repair import boundary_loops, close_holes

#: The cube as six outward quads (the corners of cages.cube, x-major).
CUBE_QUADS = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4],
              [1, 5, 7, 3]]


def _flat(polygons):
    return [len(p) for p in polygons], [i for p in polygons for i in p]


def _closed(points, polygons, fill):
    triangles = [[p[0], p[j], p[j + 1]] for p in polygons for j in range(1, len(p) - 1)]
    return us.validate_cage(points, np.vstack([triangles, fill]))


def test_the_quads_cube_holds_together_before_a_face_is_taken_out():
    v, _ = cube()
    counts, indices = _flat(CUBE_QUADS)
    assert close_holes(v, counts, indices).loops == []


@pytest.mark.parametrize("missing", [[0], [1], [0, 1]])
def test_missing_quads_are_filled_so_that_the_cage_validates(missing):
    v, _ = cube()
    kept = [q for k, q in enumerate(CUBE_QUADS) if k not in missing]
    counts, indices = _flat(kept)
    repair = close_holes(v, counts, indices)
    assert len(repair.loops) == len(missing)
    assert repair.per_loop == [2] * len(missing) and len(repair.triangles) == 2 * len(missing)
    cage = _closed(v, kept, repair.triangles)               # closed, manifold, outward
    assert np.isclose(cage.volume, 1.0)


def test_two_holes_of_triangles_are_two_loops_filled_with_the_cages_own_points():
    v, f = icosphere(1)
    first = 0
    neighbour = next(k for k in range(1, len(f)) if len(set(f[0]) & set(f[k])) == 2)
    far = next(k for k in range(len(f))
               if not set(f[k]) & (set(f[first]) | set(f[neighbour])))
    kept = np.delete(f, [first, neighbour, far], axis=0)
    repair = close_holes(v, [3] * len(kept), kept.ravel())
    assert sorted(len(loop) for loop in repair.loops) == [3, 4]
    assert sorted(repair.per_loop) == [1, 2]
    assert "filled 2 holes" in repair.describe()
    cage = us.validate_cage(v, np.vstack([kept, repair.triangles]))
    # the triangle hole gets its face back; the quad hole one of its two diagonals
    assert any(sorted(t) == sorted(f[far].tolist()) and
               (np.roll(t, -t.index(f[far][0]))[:3] == f[far]).all()
               for t in repair.triangles.tolist())
    assert abs(cage.volume - us.validate_cage(v, f).volume) < 0.01 * cage.volume


def test_loops_follow_the_faces_edges_and_the_fill_runs_against_them():
    v, _ = cube()
    kept = CUBE_QUADS[1:]
    counts, indices = _flat(kept)
    (loop,) = boundary_loops(counts, indices, len(v))
    directed = {(a, b) for p in kept for a, b in zip(p, p[1:] + p[:1])}
    assert all((a, b) in directed for a, b in zip(loop, np.roll(loop, -1)))
    fill = close_holes(v, counts, indices).triangles
    fill_edges = {(t[i], t[(i + 1) % 3]) for t in fill.tolist() for i in range(3)}
    assert all((b, a) in fill_edges for a, b in zip(loop.tolist(), np.roll(loop, -1).tolist()))


def test_a_hole_that_touches_itself_or_a_bad_orientation_is_refused_with_the_reason():
    v, f = icosphere(1)
    hub = int(np.argmax(np.bincount(f.ravel())))
    around = np.flatnonzero((f == hub).any(axis=1))
    # two faces around one vertex that share no edge: the two holes meet at the vertex
    a = around[0]
    b = next(k for k in around[1:] if len(set(f[a]) & set(f[k])) == 1)
    kept = np.delete(f, [a, b], axis=0)
    with pytest.raises(ValueError, match=f"cage vertex {hub} starts two boundary edges"):
        close_holes(v, [3] * len(kept), kept.ravel())
    flipped = f.copy()
    flipped[0] = flipped[0, ::-1]
    with pytest.raises(ValueError, match="same direction: their orientation is inconsistent"):
        close_holes(v, [3] * len(flipped), flipped.ravel())


def test_a_fill_that_would_cross_the_cage_is_refused():
    # A cube whose top is missing and whose top corners are pushed down and across, so that
    # the only fill of the top loop crosses the sides
    v, _ = cube()
    v = v.copy()
    v[[5, 7], 2] = -1.0
    kept = CUBE_QUADS[:1] + CUBE_QUADS[2:]
    counts, indices = _flat(kept)
    with pytest.raises(ValueError, match="cannot be filled|still has problems"):
        close_holes(v, counts, indices)


def _open_cage_scene(path):
    """A scene with an open cube cage (its top quad missing) around a small grid of points."""
    stage = Usd.Stage.CreateNew(str(path))
    v, _ = cube(2.0)
    kept = [q for k, q in enumerate(CUBE_QUADS) if k != 1]
    counts, indices = _flat(kept)
    cage = UsdGeom.Mesh.Define(stage, "/World/Cage")
    cage.CreatePointsAttr(Vt.Vec3fArray.FromNumpy((v - 1.0).astype(np.float32)))
    cage.CreateFaceVertexCountsAttr(counts)
    cage.CreateFaceVertexIndicesAttr(indices)
    g = np.linspace(-0.5, 0.5, 4)
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    UsdGeom.Points.Define(stage, "/World/Body").CreatePointsAttr(
        Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    stage.GetRootLayer().Save()
    return path


def test_cage_repair_on_the_command_line_and_the_bind_that_follows(tmp_path, run_cli):
    scene = _open_cage_scene(tmp_path / "scene.usda")
    before = scene.read_bytes()
    refused = run_cli("bind", scene, "--cage", "/World/Cage", "--meshes", "/World/Body",
                      "-o", tmp_path / "bind.usdc")
    assert refused.returncode == 1
    one_error_line(refused, "not closed", r"usdsomigliana cage .* --repair /World/Cage")
    result = run_cli("cage", scene, "--repair", "/World/Cage", "-o", tmp_path / "fixed.usda")
    assert result.returncode == 0, result.stderr
    assert "filled 1 hole (4 edges with 2 triangles)" in result.stdout
    assert scene.read_bytes() == before                    # the input is untouched
    checked = run_cli("check", tmp_path / "fixed.usda", "--cage", "/World/Cage")
    assert checked.returncode == 0, checked.stdout + checked.stderr
    bound = run_cli("bind", tmp_path / "fixed.usda", "--cage", "/World/Cage", "--meshes",
                    "/World/Body", "--tolerance", "0", "-o", tmp_path / "bind.usdc")
    assert bound.returncode == 0, bound.stderr
    again = run_cli("cage", tmp_path / "fixed.usda", "--repair", "/World/Cage", "-o",
                    tmp_path / "again.usda")
    assert again.returncode == 0 and "nothing to fill" in again.stdout
    assert not (tmp_path / "again.usda").exists()
    missing = run_cli("cage", scene, "--repair", "/World/Nope", "-o", tmp_path / "x.usda")
    assert missing.returncode == 1
    one_error_line(missing, "cage /World/Nope does not exist")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bind.usdc", "fixed.usda",
                                                          "scene.usda"]
