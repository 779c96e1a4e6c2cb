"""Cage checks before any bind: every problem of a triangle cage (cage_checks), the cages a
stage names and their problems on the stage (usd.cage_check), and what ``check`` reports."""

from __future__ import annotations

import re

import cages
import numpy as np
import pytest
from numpy.testing import assert_array_equal
from pxr import Gf, Usd, UsdGeom

import usd_somigliana.usd as su
from usd_somigliana import validate_cage
from usd_somigliana.demo import limb_cage
from usd_somigliana.geometry.cage_checks import cage_problems, self_intersections
from usd_somigliana.usd.validation import validate

# --- hand-made cages ----------------------------------------------------------------------


def two_tetrahedra_at_a_vertex():
    """A tetrahedron and its copy moved by +x so that they meet at vertex 1 only: every edge
    has two faces, and vertex 1 joins two fans (a bowtie)."""
    v, f = cages.tetrahedron()
    w = np.vstack([v, v[1:] + v[1]])                     # copies of vertices 1, 2, 3: 4, 5, 6
    return w, np.vstack([f, np.where(f == 0, 1, f + 3)])


def two_boxes_at_an_edge():
    """Two unit cubes, the second moved by (1, 1, 0), sharing the edge (6, 7) at x = y = 1."""
    v, f = cages.cube()
    moved = v + [1.0, 1.0, 0.0]
    index = np.r_[6, 7, np.arange(8, 14)]                 # its (0, 0, z) corners are 6 and 7
    return np.vstack([v, moved[2:]]), np.vstack([f, index[f]])


def folded_box():
    """A unit cube whose corner 7 is pushed through the bottom to (0.5, 0.5, -0.5): its six
    faces pass through the two faces of the bottom (z = 0: faces 8 and 9)."""
    v, f = cages.cube()
    v = v.copy()
    v[7] = [0.5, 0.5, -0.5]
    return v, f


def sliver_box():
    """A unit cube whose face (0, 1, 3) is split at a vertex 1.4e-7 off the edge (0, 1):
    the sliver face 13 (0, 1, 8) has nonzero area in float64 but not at float32 precision."""
    v, f = cages.cube()
    v = np.vstack([v, [[-1e-7, -1e-7, 0.5]]])
    keep = [tuple(x) != (0, 1, 3) for x in f.tolist()]
    return v, np.vstack([f[keep], [[0, 8, 3], [8, 1, 3], [0, 1, 8]]])


def two_boxes(offset, scale=1.0, inward=False):
    """A unit cube and a second one scaled and moved by ``offset`` (reversed if ``inward``)."""
    v, f = cages.cube()
    g = f[:, ::-1] if inward else f
    return np.vstack([v, offset + scale * v]), np.vstack([f, g + 8])


def kinds(problems):
    return [p.kind for p in problems]


# --- cage_problems -------------------------------------------------------------------------

CLEAN = {**cages.CAGES_3D, "icosphere(3)": lambda: cages.icosphere(3), "demo": limb_cage,
         "cavity": lambda: two_boxes(0.25, 0.5, inward=True),
         "apart": lambda: two_boxes(3.0)}


@pytest.mark.parametrize("name", CLEAN)
def test_clean_cages_report_nothing(name):
    v, f = CLEAN[name]()
    assert cage_problems(v, f) == []
    assert self_intersections(v, f).shape == (0, 2)


def test_reports_an_open_box_with_its_first_boundary_edge():
    v, f = cages.cube()
    problems = cage_problems(v, f[:-1])                   # face (1, 7, 3) removed
    assert kinds(problems) == ["notClosed"] and problems[0].severity == "error"
    assert problems[0].message == ("cage is not closed: edge (1, 3) has 1 adjacent face "
                                   "(3 boundary edges)")


def test_reports_a_bowtie_vertex_and_validate_cage_refuses_it():
    v, f = two_tetrahedra_at_a_vertex()
    problems = cage_problems(v, f)
    assert kinds(problems) == ["bowtieVertex"] and problems[0].severity == "error"
    message = "cage is not a 2-manifold: vertex 1 joins 2 separate fans of faces (1 such vertex)"
    assert problems[0].message == message
    with pytest.raises(ValueError, match=re.escape(message)):
        validate_cage(v, f)


def test_bind_refuses_a_bowtie_cage():
    stage = _stage(*two_tetrahedra_at_a_vertex())
    UsdGeom.Points.Define(stage, "/Body").CreatePointsAttr([(0.2, 0.2, 0.2)])
    with pytest.raises(ValueError, match=r"cage /Cage .*vertex 1 joins 2 separate fans"):
        su.bind(stage, "/Cage", "/Body")
    assert not stage.GetPrimAtPath("/Body").HasAPI(su.SCHEMA_NAME)


def test_reports_an_edge_of_four_faces_and_no_bowtie_at_its_ends():
    v, f = two_boxes_at_an_edge()
    problems = cage_problems(v, f)
    assert kinds(problems) == ["nonManifoldEdge"]
    assert problems[0].message.startswith("cage is not a 2-manifold: edge (6, 7) has 4 "
                                          "adjacent faces [")
    assert problems[0].message.endswith("(1 such edge)")


def test_reports_an_inward_box():
    v, f = cages.cube()
    problems = cage_problems(v, f[:, ::-1])
    assert kinds(problems) == ["inward"] and "signed volume -1" in problems[0].message


def test_reports_a_box_folded_through_itself_as_a_warning():
    v, f = folded_box()
    problems = cage_problems(v, f)
    assert kinds(problems) == ["selfIntersection"] and problems[0].severity == "warning"
    pairs = self_intersections(v, f)
    first = pairs[0].tolist()
    assert problems[0].message.startswith(
        f"cage intersects itself: faces {first[0]} and {first[1]} cross "
        f"({len(pairs)} intersecting pairs of ")
    at_7 = set(np.flatnonzero((f == 7).any(axis=1)).tolist())
    for pair in pairs.tolist():                           # a bottom face and one at vertex 7
        assert len({8, 9} & set(pair)) == 1 and len(at_7 & set(pair)) == 1
    assert_array_equal(pairs, _reference_pairs(v, f))


def test_reports_a_face_too_thin_for_float32():
    v, f = sliver_box()
    validate_cage(v, f)                                   # float64 checks accept it
    problems = cage_problems(v, f)
    assert kinds(problems) == ["thinFaces"] and problems[0].severity == "error"
    assert "1 face too thin for float32 points (face 13 [0, 1, 8]: height 1.41e-07" in \
        problems[0].message


def test_reports_interpenetrating_boxes_and_agrees_with_the_winding_test():
    from usd_somigliana.binding.extension import overlapping_faces

    v, f = two_boxes(0.5)
    problems = cage_problems(v, f)
    assert kinds(problems) == ["selfIntersection"]
    crossing = np.unique(self_intersections(v, f))
    # the faces that cross are those the winding-number probes find inside the other box
    assert_array_equal(crossing, overlapping_faces(validate_cage(v, f)))
    assert f"of {crossing.size} faces)" in problems[0].message


def test_reports_nested_and_inward_components():
    problems = cage_problems(*two_boxes(0.25, 0.5))       # a box inside a box, both outward
    assert kinds(problems) == ["nestedComponent"] and problems[0].severity == "warning"
    assert problems[0].message.startswith("cage component of face 12 (12 faces) lies inside")
    problems = cage_problems(*two_boxes(3.0, 0.5, inward=True))      # an inward box apart
    assert kinds(problems) == ["inwardComponent"]
    assert problems[0].message.startswith("cage component of face 12 (12 faces) is oriented "
                                          "inward")


def test_reports_every_kind_once_with_first_instance_and_count():
    v, f = cages.cube()
    w = np.vstack([v, [[5, 5, 5], [6, 6, 6]]])            # two unused vertices
    # face (1, 7, 3) removed, face 11 is face 0 (0, 1, 3) again: edges (1, 7) and (7, 3) have
    # one face, (0, 1) and (3, 0) three, and (1, 3) two that run the same way
    g = np.vstack([f[:-1], f[:1]])
    problems = cage_problems(w, g)
    assert kinds(problems) == ["unusedVertex", "notClosed", "nonManifoldEdge",
                               "inconsistentOrientation", "selfIntersection"]
    messages = [p.message for p in problems]
    assert messages[0] == "cage vertex 8 is not used by any face (2 unused vertices)"
    assert messages[1].endswith("(2 boundary edges)")
    assert messages[2].startswith("cage is not a 2-manifold: edge (0, 1) has 3 adjacent faces "
                                  "[0, 5, 11]") and messages[2].endswith("(2 such edges)")
    assert messages[3] == ("cage is not consistently oriented: faces [0, 11] traverse edge "
                           "(1, 3) in the same direction (1 such edge)")
    assert re.search(r"faces 0 and 11 cross \(1 intersecting pair of 2 faces\)", messages[4])


def test_reports_points_and_indices_it_cannot_use_and_raises_on_shapes():
    v, f = cages.cube()
    w = v.copy()
    w[3] = np.nan
    assert kinds(cage_problems(w, f)) == ["nonFinitePoints"]
    g = f.copy()
    g[4, 2] = 8
    problems = cage_problems(v, g)
    assert kinds(problems) == ["indexOutOfRange"] and "face 4 is [0, 4, 8]" in problems[0].message
    with pytest.raises(ValueError, match=r"cage_faces must be \(F, 3\) integers; got shape"):
        cage_problems(v, f[:, :2])
    with pytest.raises(ValueError, match="cage_points must be finite"):
        self_intersections(w, f)


# --- self_intersections --------------------------------------------------------------------


def _segment_hits_triangle(p, q, tri) -> bool:
    """Moller-Trumbore: does the closed segment p-q meet the triangle (generic position)?"""
    e1, e2 = tri[1] - tri[0], tri[2] - tri[0]
    d = q - p
    h = np.cross(d, e2)
    det = e1 @ h
    if abs(det) < 1e-15:
        return False
    s = p - tri[0]
    u = (s @ h) / det
    k = np.cross(s, e1)
    w = (d @ k) / det
    t = (e2 @ k) / det
    return 0 <= u <= 1 and 0 <= w <= 1 and u + w <= 1 and 0 <= t <= 1


def _reference_pairs(points, faces):
    """Pairs of triangles in generic position that meet, one pair at a time: an edge of one
    crosses the other (with a common vertex, the edge opposite to it)."""
    out = []
    for i in range(len(faces)):
        for j in range(i + 1, len(faces)):
            a, b = faces[i], faces[j]
            common = set(a) & set(b)
            ea = [(a[k], a[(k + 1) % 3]) for k in range(3)]
            eb = [(b[k], b[(k + 1) % 3]) for k in range(3)]
            ea = [e for e in ea if not common & set(e)]
            eb = [e for e in eb if not common & set(e)]
            if (any(_segment_hits_triangle(points[p], points[q], points[b]) for p, q in ea)
                    or any(_segment_hits_triangle(points[p], points[q], points[a])
                           for p, q in eb)):
                out.append((i, j))
    return np.array(out, dtype=np.int64).reshape(-1, 2)


def test_random_triangles_agree_with_a_pairwise_reference():
    rng = np.random.default_rng(0)
    centres = rng.uniform(0, 1, (120, 1, 3))
    points = (centres + rng.normal(0, 0.12, (120, 3, 3))).reshape(-1, 3)
    faces = np.arange(points.shape[0]).reshape(-1, 3)
    expected = _reference_pairs(points, faces)
    assert len(expected) > 20                             # the test has crossings to find
    assert_array_equal(self_intersections(points, faces), expected)


def test_triangles_sharing_a_vertex_agree_with_the_reference():
    """Pairs of triangles of one common vertex: they cross when they go the same way from it
    (the edge opposite the vertex of one goes through the other)."""
    rng = np.random.default_rng(1)
    points, faces = [], []
    for k in range(200):
        points.append(np.vstack([np.zeros(3), rng.normal(size=(4, 3))]))
        faces += [[5 * k, 5 * k + 1, 5 * k + 2], [5 * k, 5 * k + 3, 5 * k + 4]]
    points = np.vstack(points) + np.repeat(10.0 * np.arange(200), 5)[:, None]   # far apart
    faces = np.array(faces)
    expected = _reference_pairs(points, faces)
    assert 20 < len(expected) < 180                        # crossing and not crossing
    assert_array_equal(self_intersections(points, faces), expected)


def test_coplanar_faces():
    square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    # two triangles of a square: a common edge, side by side
    assert self_intersections(square, [[0, 1, 2], [0, 2, 3]]).size == 0
    # folded onto each other about the common edge (0, 2), and the same face twice
    flat = np.vstack([square, [[0.8, 0.3, 0]]])
    assert_array_equal(self_intersections(flat, [[0, 1, 2], [2, 0, 4]]), [[0, 1]])
    assert_array_equal(self_intersections(flat, [[0, 1, 2], [2, 1, 0]]), [[0, 1]])
    # overlapping, no common vertex: a vertex inside, edges crossing, one inside the other
    more = np.vstack([square, [[0.2, 0.1, 0], [2, 0.1, 0], [0.2, 2, 0]]])
    assert_array_equal(self_intersections(more, [[0, 1, 2], [4, 5, 6]]), [[0, 1]])
    small = np.vstack([square * 3, square[:3] * 0.5 + [1, 0.25, 0]])
    assert_array_equal(self_intersections(small, [[0, 1, 2], [4, 5, 6]]), [[0, 1]])
    star = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0, 0.6, 0], [1, 0.6, 0],
                     [0.5, -0.4, 0]])                      # only edges cross
    assert_array_equal(self_intersections(star, [[0, 1, 2], [3, 5, 4]]), [[0, 1]])
    star[3:] += [5, 0, 0]                                   # apart
    assert self_intersections(star, [[0, 1, 2], [3, 5, 4]]).size == 0
    # a common vertex, coplanar: overlapping wedges cross, wedges side by side do not
    fan = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [-1, 1, 0]], float)
    assert_array_equal(self_intersections(fan, [[0, 1, 2], [0, 3, 2]]), [[0, 1]])
    assert self_intersections(fan, [[0, 1, 3], [0, 2, 4]]).size == 0


def test_self_intersections_follow_a_rigid_motion():
    rng = np.random.default_rng(2)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    for v, f in (folded_box(), two_boxes(0.5), two_tetrahedra_at_a_vertex()):
        moved = v @ q.T + rng.normal(size=3) * 10
        assert_array_equal(self_intersections(moved, f), self_intersections(v, f))


# --- on a stage ----------------------------------------------------------------------------


def _stage(points, faces, counts=None, path="/Cage"):
    """An in-memory stage with a cage Mesh (triangles unless ``counts`` says otherwise)."""
    stage = Usd.Stage.CreateInMemory()
    _mesh(stage, path, points, faces, counts)
    return stage


def _mesh(stage, path, points, faces, counts=None):
    faces = np.asarray(faces)
    if counts is None:
        counts = [faces.shape[1]] * len(faces)
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr([Gf.Vec3f(*map(float, p)) for p in points])
    mesh.CreateFaceVertexCountsAttr(list(counts))
    mesh.CreateFaceVertexIndicesAttr(faces.ravel().tolist())
    return mesh


def _name_cage(stage, user="/Body", cage="/Cage"):
    body = UsdGeom.Points.Define(stage, user)
    body.CreatePointsAttr([(0.5, 0.5, 0.5)])
    body.GetPrim().CreateRelationship("somigliana:cage").SetTargets([cage])


def test_check_cage_reads_the_cage_as_bind_does():
    v, f = cages.cube()
    assert su.check_cage(_stage(v, f), "/Cage") == []
    stage = _stage(v, f[:, ::-1])                         # reversed, but left-handed
    UsdGeom.Mesh(stage.GetPrimAtPath("/Cage")).CreateOrientationAttr(UsdGeom.Tokens.leftHanded)
    assert su.check_cage(stage, "/Cage") == []
    stage = _stage(v, f)                                  # mirrored: read reversed, outward
    UsdGeom.Xformable(stage.GetPrimAtPath("/Cage")).AddScaleOp().Set(Gf.Vec3f(-1, 1, 1))
    assert su.check_cage(stage, "/Cage") == []
    quads = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4],
                      [1, 5, 7, 3]])
    assert su.check_cage(_stage(v, quads), "/Cage") == []
    stage = _stage(v, f[:-1])
    problems = su.check_cage(stage, "/Cage")
    assert kinds(problems) == ["notClosed"]
    assert problems[0].message == ("cage /Cage (in world space at the default time): cage is "
                                   "not closed: edge (1, 3) has 1 adjacent face (3 boundary "
                                   "edges)")


def test_check_cage_reads_only_sampled_points_where_bind_does():
    v, f = cages.cube()
    stage = _stage(v, f[:-1])
    points = UsdGeom.Mesh(stage.GetPrimAtPath("/Cage")).GetPointsAttr()
    points.Clear()
    points.Set([Gf.Vec3f(*p) for p in v], 5.0)
    problems = su.check_cage(stage, "/Cage")
    assert kinds(problems) == ["notClosed"] and "at time 5)" in problems[0].message
    assert "at time 7)" in su.check_cage(stage, "/Cage", time=7)[0].message


def test_check_cage_reports_what_stops_reading_it():
    v, f = cages.cube()
    stage = _stage(v, f)
    assert [(p.kind, p.message) for p in su.check_cage(stage, "/Gone")] == [
        ("missing", "cage /Gone does not exist on the stage")]
    UsdGeom.Xform.Define(stage, "/Group")
    assert [(p.kind, p.message) for p in su.check_cage(stage, "/Group")] == [
        ("notAMesh", "cage /Group is not a Mesh (type 'Xform')")]
    UsdGeom.Mesh.Define(stage, "/Empty")
    assert kinds(su.check_cage(stage, "/Empty")) == ["invalidFaces", "noPoints"]
    problems = su.check_cage(_stage(*_l_prism_of_polygons()), "/Cage")
    # the fans of the concave caps fold over themselves (the cage as bind would split it)
    assert kinds(problems) == ["untriangulable", "selfIntersection"]
    assert problems[0].severity == "error"
    assert problems[0].message.startswith("cage /Cage face 0 cannot be triangulated: it is not "
                                          "convex (at vertex 3)")
    assert problems[0].message.endswith("(2 such faces); split it into convex faces")
    with pytest.raises(ValueError, match="cage_path"):
        su.check_cage(stage, "Cage")


def _l_prism_of_polygons():
    """An extruded L whose caps are single (concave) hexagons and whose sides are quads."""
    poly = cages.l_shape_polygon()
    v = np.vstack([np.c_[poly, np.zeros(6)], np.c_[poly, np.ones(6)]])
    faces = [list(range(5, -1, -1)), list(range(6, 12))]
    faces += [[i, (i + 1) % 6, (i + 1) % 6 + 6, i + 6] for i in range(6)]
    return v, np.concatenate(faces), [6, 6] + [4] * 6


def test_named_cages_are_every_target_bound_or_not():
    v, f = cages.cube()
    stage = _stage(v, f)
    _mesh(stage, "/Other", v + 3, f)
    assert su.named_cages(stage) == []
    _name_cage(stage, "/B", "/Other")
    _name_cage(stage, "/A", "/Cage")
    _name_cage(stage, "/C", "/Cage")
    _name_cage(stage, "/D", "/Gone")                      # a target that does not exist
    su.bind(stage, "/Cage", "/A")                         # bound or not
    assert [str(p.GetPath()) for p in su.named_cages(stage)] == ["/Cage", "/Other"]


def test_validate_reports_an_open_cage_that_nothing_is_bound_to():
    v, f = cages.cube()
    stage = _stage(v, f[:-1])
    _name_cage(stage)
    errors = [e for e in validate(stage) if e.GetIdentifier().startswith(
        "usdSomigliana:CageValidator.")]
    assert [(e.GetIdentifier(), str(e.GetType()).rsplit(".", 1)[-1]) for e in errors] == [
        ("usdSomigliana:CageValidator.CageNotClosed", "Error")]
    assert str(errors[0].GetSites()[0].GetPrim().GetPath()) == "/Cage"
    assert errors[0].GetMessage().startswith("cage /Cage (in world space at the default time)"
                                             ": cage is not closed: edge (1, 3)")


def test_validate_reports_a_bound_cage_problem_once_on_the_cage(monkeypatch):
    from usd_somigliana.util import tolerances

    stage = _stage(*sliver_box())
    _name_cage(stage)
    monkeypatch.setattr(tolerances, "THIN_FACE", 0.0)     # a binding made before the check
    su.bind(stage, "/Cage", "/Body")
    monkeypatch.undo()
    found = [(e.GetIdentifier(), str(e.GetSites()[0].GetPrim().GetPath()))
             for e in validate(stage)]
    assert found == [("usdSomigliana:CageValidator.CageThinFaces", "/Cage")]
    # the binding's own check still finds it (info and reads use it)
    assert kinds(su.binding_status(stage.GetPrimAtPath("/Body"))) == ["CageThinFaces"]


def test_validate_passes_the_demo_cage(tmp_path):
    from usd_somigliana import demo

    path = demo.write_demo_scene(tmp_path / "scene.usda", n_around=12, n_rows=8, n_rings=4,
                                 frames=3)
    stage = Usd.Stage.Open(str(path))
    cage = stage.GetPrimAtPath("/World/Cage")
    assert su.check_cage(stage, cage.GetPath()) == []
    _name_cage(stage, "/World/Body", "/World/Cage")
    assert su.named_cages(stage) == [cage]
    assert [e.GetIdentifier() for e in validate(stage)] == [
        "usdSomigliana:SchemaNotAppliedValidator.SchemaNotApplied"]   # the relationship only
