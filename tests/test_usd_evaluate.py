"""Stage evaluation: baked points, extent, normals and velocities; file wrappers; refusals.

Every value is checked against an independent computation: the numpy deformer on
world-space cage points computed through Gf, mapped back to local space through Gf, and
normals and velocities computed with plain loops from the written points.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import tolerances as tol
from cages import cube
from numpy.testing import assert_allclose, assert_array_equal
from pxr import Gf, Sdf, Usd, UsdGeom, Vt
from scenes import BODY, CAGE, COUNTS, GRID, INDICES, composed, set_points, shot

import usd_somigliana.usd as su
from usd_somigliana import deform


def _gf_points(prim, points, time, inverse=False):
    m = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time)
    if inverse:
        m = m.GetInverse()
    return np.array([list(m.Transform(Gf.Vec3d(*map(float, p)))) for p in points])


def _gf_vectors(prim, vectors, time):
    m = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time).GetInverse()
    return np.array([list(m.TransformDir(Gf.Vec3d(*map(float, p)))) for p in vectors])


def reference(stage, path, t, **params):
    """The numpy deform of the stored binding by the Gf world-space cage at t: (world, local)."""
    prim = stage.GetPrimAtPath(path)
    binding, info = su.read_binding(prim)
    cage = info.cage
    time = Usd.TimeCode(t)
    cage_world = _gf_points(cage, np.asarray(UsdGeom.Mesh(cage).GetPointsAttr().Get(time)), time)
    world = deform(binding, cage_world, dtype=np.float64, **params)
    return world, _gf_points(prim, world, time, inverse=True), binding


def _points(stage, path, t):
    return np.asarray(UsdGeom.PointBased(stage.GetPrimAtPath(path)).GetPointsAttr().Get(t),
                      dtype=np.float64)


def _atol(binding, poisson_ratio=0.3):
    # deform_stage evaluates in float32: FLOAT32_EVAL times the cage size at nu = 0.3, with
    # the 1/(1 - 2 nu) growth of the float32 error towards nu = 0.5 (deform's docstring).
    return tol.FLOAT32_EVAL * binding.cage.size * max(1.0, 0.4 / (1.0 - 2.0 * poisson_ratio))


def _is_empty(layer):
    return len(layer.rootPrims) == 0


FRAMES = [1.0, 2.5, 4.0, 7.0, 10.0]


# --- points and extent ------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["somigliana", "green", "meanValue"])
def test_points_equal_numpy_deform_of_the_world_space_cage_in_local_space(kind):
    stage = shot()
    su.bind(stage, CAGE, BODY, time=1, coordinates=kind)
    layer = Sdf.Layer.CreateAnonymous(".usda")
    report = su.deform_stage(stage, FRAMES, layer)
    assert report.prims == [Sdf.Path(BODY)] and report.cages == [Sdf.Path(CAGE)]
    assert report.frames == FRAMES and report.n_points == len(GRID)
    out = composed(stage, layer)
    moved = 0.0
    for t in FRAMES:
        _, local, binding = reference(stage, BODY, t)
        got = _points(out, BODY, t)
        assert_allclose(got, local, rtol=0, atol=_atol(binding))
        moved = max(moved, np.abs(local - GRID).max())
        extent = np.asarray(UsdGeom.Mesh(out.GetPrimAtPath(BODY)).GetExtentAttr().Get(t))
        assert_array_equal(extent, np.asarray(UsdGeom.PointBased.ComputeExtent(
            Vt.Vec3fArray.FromNumpy(got.astype(np.float32)))))
    assert moved > 1.0  # the transforms and the cage really moved the points
    # Exactly the written samples; the input and its primvars untouched.
    assert out.GetPrimAtPath(BODY).GetAttribute("points").GetTimeSamples() == FRAMES
    assert stage.GetPrimAtPath(BODY).GetAttribute("points").GetTimeSamples() == []
    st = out.GetPrimAtPath(BODY).GetAttribute("primvars:st")
    assert st.GetPropertyStack(Usd.TimeCode.Default())[0].layer == stage.GetRootLayer()


def test_over_specs_only_and_the_layer_is_refused_when_the_stage_composes_it():
    stage = shot()
    su.bind(stage, CAGE, BODY, time=1)
    layer = Sdf.Layer.CreateAnonymous(".usda")
    su.deform_stage(stage, "1:3", layer)
    specs = []
    layer.Traverse(Sdf.Path.absoluteRootPath,
                   lambda p: specs.append(layer.GetPrimAtPath(p)) if p.IsPrimPath() else None)
    assert specs and all(s.specifier == Sdf.SpecifierOver for s in specs)
    assert layer.GetPrimAtPath(CAGE) is None  # the cage is not written
    with pytest.raises(ValueError, match="one of the layers of the stage"):
        su.deform_stage(stage, "1:3", stage.GetRootLayer())


# --- normals ----------------------------------------------------------------------------

def _direct_face_vectors(P, counts, indices, left=False):
    out, start = [], 0
    for c in counts:
        idx = indices[start:start + c]
        start += c
        a = np.zeros(3)
        for j in range(c):
            a += np.cross(P[idx[j]], P[idx[(j + 1) % c]])
        out.append(-0.5 * a if left else 0.5 * a)
    return np.array(out)


def _direct_vertex_normals(P, counts, indices, left=False):
    faces = _direct_face_vectors(P, counts, indices, left)
    acc = np.zeros_like(P)
    start = 0
    for f, c in enumerate(counts):
        for i in indices[start:start + c]:
            acc[i] += faces[f]
        start += c
    return acc / np.linalg.norm(acc, axis=1)[:, None]


def _direct_face_varying(P, counts, indices, corner_in):
    """Per corner: sum of the area vectors of the faces at its point whose input corner normal
    there is within 1 degree of its own, normalised."""
    faces = _direct_face_vectors(P, counts, indices)
    face_of = np.repeat(np.arange(len(counts)), counts)
    unit_in = corner_in / np.linalg.norm(corner_in, axis=1)[:, None]
    out = np.zeros((len(indices), 3))
    for c in range(len(indices)):
        for d in range(len(indices)):
            if indices[d] == indices[c] and unit_in[c] @ unit_in[d] >= np.cos(np.radians(1)):
                out[c] += faces[face_of[d]]
    return out / np.linalg.norm(out, axis=1)[:, None]


def test_vertex_normals_are_recomputed_from_the_written_points():
    stage = shot()
    body = UsdGeom.Mesh(stage.GetPrimAtPath(BODY))
    body.GetNormalsAttr().Set([(0, 0, 1)] * len(GRID))
    body.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    su.bind(stage, CAGE, BODY, time=1)
    layer = Sdf.Layer.CreateAnonymous(".usda")
    report = su.deform_stage(stage, FRAMES, layer)
    assert report.lines() == []
    out = composed(stage, layer)
    mesh = UsdGeom.Mesh(out.GetPrimAtPath(BODY))
    for t in FRAMES:
        P = np.asarray(mesh.GetPointsAttr().Get(t), dtype=np.float64)
        got = np.asarray(mesh.GetNormalsAttr().Get(t))
        assert_allclose(got, _direct_vertex_normals(P, COUNTS, INDICES),
                        atol=tol.UNIT_VECTOR_FLOAT32)
    assert mesh.GetNormalsInterpolation() == UsdGeom.Tokens.vertex


@pytest.mark.parametrize("style", ["flat", "smooth", "crease"])
def test_face_varying_normals_keep_the_input_smoothing(style):
    stage = shot()
    faces = _direct_face_vectors(GRID, COUNTS, INDICES)
    faces /= np.linalg.norm(faces, axis=1)[:, None]
    face_of = np.repeat(np.arange(len(COUNTS)), COUNTS)
    if style == "flat":          # every corner its face's normal: all edges hard
        corner = faces[face_of]
        cos = np.einsum("ij,kj->ik", faces, faces)
        assert cos[~np.eye(len(faces), dtype=bool)].max() < np.cos(np.radians(1))
    elif style == "smooth":      # every corner its point's normal: no hard edge
        corner = _direct_vertex_normals(GRID, COUNTS, INDICES)[INDICES]
    else:                        # smooth, but the two triangles split from the quads
        vertex = _direct_vertex_normals(GRID, COUNTS, INDICES)[INDICES]
        corner = np.where((face_of >= 3)[:, None], faces[face_of], vertex)
    pv = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(BODY)).CreatePrimvar(
        "normals", Sdf.ValueTypeNames.Normal3fArray, UsdGeom.Tokens.faceVarying)
    pv.Set(Vt.Vec3fArray.FromNumpy(corner.astype(np.float32)))
    su.bind(stage, CAGE, BODY, time=1)
    layer = Sdf.Layer.CreateAnonymous(".usda")
    su.deform_stage(stage, FRAMES, layer)
    out = composed(stage, layer)
    pv = UsdGeom.PrimvarsAPI(out.GetPrimAtPath(BODY)).GetPrimvar("normals")
    corner_in = np.asarray(corner, dtype=np.float32).astype(np.float64)
    for t in FRAMES:
        P = _points(out, BODY, t)
        got = np.asarray(pv.Get(t))
        want = _direct_face_varying(P, COUNTS, np.array(INDICES), corner_in)
        assert_allclose(got, want, atol=tol.UNIT_VECTOR_FLOAT32)
        if style == "flat":
            fv = _direct_face_vectors(P, COUNTS, INDICES)
            assert_allclose(got, (fv / np.linalg.norm(fv, axis=1)[:, None])[face_of],
                            atol=tol.UNIT_VECTOR_FLOAT32)
        if style == "smooth":
            assert_allclose(got, _direct_vertex_normals(P, COUNTS, INDICES)[INDICES],
                            atol=tol.UNIT_VECTOR_FLOAT32)


def test_left_handed_meshes_get_flipped_normals():
    results = []
    for orientation in (UsdGeom.Tokens.rightHanded, UsdGeom.Tokens.leftHanded):
        stage = shot()
        body = UsdGeom.Mesh(stage.GetPrimAtPath(BODY))
        body.GetOrientationAttr().Set(orientation)
        body.GetNormalsAttr().Set([(0, 0, 1)] * len(GRID))
        su.bind(stage, CAGE, BODY, time=1, coordinates="meanValue")
        layer = Sdf.Layer.CreateAnonymous(".usda")
        su.deform_stage(stage, [4.0], layer)
        out = composed(stage, layer)
        mesh = UsdGeom.Mesh(out.GetPrimAtPath(BODY))
        results.append(np.asarray(mesh.GetNormalsAttr().Get(4.0)))
    assert np.abs(results[0]).min() > 0.0
    assert_array_equal(results[1], -results[0])


def test_indexed_normals_are_written_flattened_with_the_indices_blocked():
    stage = shot()
    pv = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(BODY)).CreatePrimvar(
        "normals", Sdf.ValueTypeNames.Normal3fArray, UsdGeom.Tokens.faceVarying)
    pv.Set([(0, 0, 1)])
    pv.SetIndices(Vt.IntArray([0] * len(INDICES)))
    su.bind(stage, CAGE, BODY, time=1, coordinates="meanValue")
    layer = Sdf.Layer.CreateAnonymous(".usda")
    report = su.deform_stage(stage, [1.0, 4.0], layer)
    assert any("flattened" in line for line in report.lines())
    out = composed(stage, layer)
    out_pv = UsdGeom.PrimvarsAPI(out.GetPrimAtPath(BODY)).GetPrimvar("normals")
    assert not out_pv.IsIndexed()
    got = np.asarray(out_pv.ComputeFlattened(4.0))
    assert got.shape == (len(INDICES), 3)
    # One input normal everywhere: one smooth group per point, i.e. the vertex normals.
    P = _points(out, BODY, 4.0)
    assert_allclose(got, _direct_vertex_normals(P, COUNTS, INDICES)[INDICES],
                    atol=tol.UNIT_VECTOR_FLOAT32)


def test_uniform_normals_are_blocked_over_animated_input_normals():
    stage = shot()
    body = UsdGeom.Mesh(stage.GetPrimAtPath(BODY))
    body.GetNormalsAttr().Set([(0, 0, 1)] * len(COUNTS), 1)
    body.GetNormalsAttr().Set([(0, 1, 0)] * len(COUNTS), 10)
    body.SetNormalsInterpolation(UsdGeom.Tokens.uniform)
    su.bind(stage, CAGE, BODY, time=1, coordinates="meanValue")
    layer = Sdf.Layer.CreateAnonymous(".usda")
    report = su.deform_stage(stage, FRAMES, layer)
    assert report.notes[Sdf.Path(BODY)] == [
        ("normals blocked (value block in the output layer): they cannot be recomputed from "
         "the deformed points because they have uniform interpolation")]
    out = composed(stage, layer)
    attr = out.GetPrimAtPath(BODY).GetAttribute("normals")
    assert all(attr.Get(t) is None for t in FRAMES + [5.5])
    assert not attr.HasAuthoredValue()


# --- velocities -------------------------------------------------------------------------

def test_velocities_are_per_second_differences_of_sub_frame_samples():
    stage = shot()
    stage.SetTimeCodesPerSecond(48)
    su.bind(stage, CAGE, BODY, time=1, coordinates="green")
    layer = Sdf.Layer.CreateAnonymous(".usda")
    frames = su.parse_frames("3:4x0.25")
    report = su.deform_stage(stage, "3:4x0.25", layer)
    # the cage is animated beyond both ends: the end velocities difference the neighbours
    # one stride out, evaluated but not written
    assert report.neighbours == (2.75, 4.25)
    wider = Sdf.Layer.CreateAnonymous(".usda")
    su.deform_stage(stage, "2.75:4.25x0.25", wider)
    reference = composed(stage, wider)
    out = composed(stage, layer)
    P = {t: _points(reference, BODY, t) for t in su.parse_frames("2.75:4.25x0.25")}
    attr = UsdGeom.Mesh(out.GetPrimAtPath(BODY)).GetVelocitiesAttr()
    assert attr.GetTimeSamples() == frames
    assert UsdGeom.Mesh(out.GetPrimAtPath(BODY)).GetPointsAttr().GetTimeSamples() == frames
    # the reference bakes other frames in other batches: its float32 points may differ by
    # CHUNK_ROUNDING (relative to max(1, |P|)), which the difference over 1/96 s amplifies
    scale = max(1.0, max(np.abs(p).max() for p in P.values()))
    atol = tol.difference_quotient(tol.CHUNK_ROUNDING * scale, 0.5 / 48.0)
    for t in frames:
        want = (P[t + 0.25] - P[t - 0.25]) / 0.5 * 48.0
        got = np.asarray(attr.Get(t))
        assert_allclose(got, want, rtol=2 * tol.FLOAT32_STORAGE, atol=atol)
    # a wrong neighbour or time scale would be far outside that bound
    assert np.abs(want).max() > 1.0 and atol < 0.05 * np.abs(want).max()


def test_velocities_are_one_sided_where_the_animation_ends():
    stage = shot()
    su.bind(stage, CAGE, BODY, time=1, coordinates="green")
    cage_samples = UsdGeom.Mesh(stage.GetPrimAtPath(CAGE)).GetPointsAttr().GetTimeSamples()
    first, last = cage_samples[0], cage_samples[-1]
    layer = Sdf.Layer.CreateAnonymous(".usda")
    report = su.deform_stage(stage, f"{first:g}:{last:g}", layer)
    assert report.neighbours == (None, None)
    out = composed(stage, layer)
    attr = UsdGeom.Mesh(out.GetPrimAtPath(BODY)).GetVelocitiesAttr()
    want = (_points(out, BODY, first + 1) - _points(out, BODY, first)) * \
        stage.GetTimeCodesPerSecond()
    assert_allclose(np.asarray(attr.Get(first)), want, rtol=2 * tol.FLOAT32_STORAGE,
                    atol=2 * tol.FLOAT32_STORAGE * np.abs(want).max())


def test_chunks_baked_within_the_whole_range_equal_one_bake():
    stage = shot()
    su.bind(stage, CAGE, BODY, time=1, coordinates="green")
    whole = Sdf.Layer.CreateAnonymous(".usda")
    su.deform_stage(stage, "1:6", whole)
    reference = composed(stage, whole)
    body = reference.GetPrimAtPath(BODY)
    scale = max(1.0, max(np.abs(_points(reference, BODY, t)).max() for t in range(1, 7)))
    # a chunk multiplies its frames (and neighbours) in batches of other shapes than the
    # whole bake, so BLAS may sum the float32 product in another order: points within
    # CHUNK_ROUNDING, which the central difference over two frames amplifies
    # (tolerances.difference_quotient); a one-sided end velocity would be off by > 0.1
    near = tol.CHUNK_ROUNDING * scale
    atol = {"points": near, "extent": near,
            "velocities": tol.difference_quotient(near, 2.0 / stage.GetTimeCodesPerSecond())}
    for spec in ("1:2", "3:5", "6"):
        layer = Sdf.Layer.CreateAnonymous(".usda")
        report = su.deform_stage(stage, spec, layer, within="1:6")
        chunk_stage = composed(stage, layer)
        chunk = chunk_stage.GetPrimAtPath(BODY)
        for t in su.parse_frames(spec):
            for name in ("points", "velocities", "extent"):
                assert_allclose(np.asarray(chunk.GetAttribute(name).Get(t)),
                                np.asarray(body.GetAttribute(name).Get(t)), rtol=0,
                                atol=atol[name], err_msg=f"{name} at {t} of {spec}")
    assert report.neighbours[0] == 5.0
    with pytest.raises(ValueError, match="within"):
        su.deform_stage(stage, "2:3", Sdf.Layer.CreateAnonymous(".usda"), within="4:8")


def test_one_frame_blocks_authored_velocities_and_accelerations():
    stage = shot()
    body = UsdGeom.Mesh(stage.GetPrimAtPath(BODY))
    body.GetVelocitiesAttr().Set([(1, 0, 0)] * len(GRID))
    body.GetAccelerationsAttr().Set([(1, 0, 0)] * len(GRID))
    su.bind(stage, CAGE, BODY, time=1, coordinates="meanValue")
    layer = Sdf.Layer.CreateAnonymous(".usda")
    # frame 20 is past the animation (1 to 10): no neighbour moves, nothing to difference
    report = su.deform_stage(stage, "20", layer)
    assert report.neighbours == (None, None)
    assert len(report.notes[Sdf.Path(BODY)]) == 2
    out = composed(stage, layer)
    mesh = UsdGeom.Mesh(out.GetPrimAtPath(BODY))
    assert mesh.GetVelocitiesAttr().Get(20) is None
    assert mesh.GetAccelerationsAttr().Get(20) is None
    # inside the animation one frame has both neighbours: its velocities are written
    layer = Sdf.Layer.CreateAnonymous(".usda")
    assert su.deform_stage(stage, "5", layer).neighbours == (4.0, 6.0)
    out = composed(stage, layer)
    mesh = UsdGeom.Mesh(out.GetPrimAtPath(BODY))
    assert mesh.GetVelocitiesAttr().GetTimeSamples() == [5.0]
    assert mesh.GetAccelerationsAttr().Get(5) is None


# --- envelope, weights, additive ----------------------------------------------------------

def test_envelope_zero_gives_the_input_and_one_half_the_midpoint():
    stage = shot()
    su.bind(stage, CAGE, BODY, time=1)
    envelope = stage.GetPrimAtPath(BODY).GetAttribute("somigliana:envelope")
    envelope.Set(0.0, 1)
    envelope.Set(1.0, 9)   # 0.5 at time 5, by USD's linear interpolation
    layer = Sdf.Layer.CreateAnonymous(".usda")
    su.deform_stage(stage, [1.0, 5.0, 9.0], layer)
    out = composed(stage, layer)
    input_points = np.asarray(GRID, dtype=np.float32).astype(np.float64)
    assert_array_equal(_points(out, BODY, 1.0), input_points)
    _, full, binding = reference(stage, BODY, 5.0)
    assert_allclose(_points(out, BODY, 5.0), 0.5 * (input_points + full), rtol=0,
                    atol=_atol(binding))
    _, full, _ = reference(stage, BODY, 9.0)
    assert_allclose(_points(out, BODY, 9.0), full, rtol=0, atol=_atol(binding))


def test_weight_primvar_masks_the_deformation_per_point():
    stage = shot()
    mask = np.linspace(0.0, 1.0, len(GRID))
    UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(BODY)).CreatePrimvar(
        "cageMask", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex).Set(
        Vt.FloatArray.FromNumpy(mask.astype(np.float32)))
    su.bind(stage, CAGE, BODY, time=1)
    body = stage.GetPrimAtPath(BODY)
    body.GetAttribute("somigliana:weightPrimvar").Set("cageMask")
    body.GetAttribute("somigliana:envelope").Set(0.8)
    layer = Sdf.Layer.CreateAnonymous(".usda")
    su.deform_stage(stage, [4.0, 10.0], layer)
    out = composed(stage, layer)
    w = 0.8 * np.asarray(mask, dtype=np.float32).astype(np.float64)[:, None]
    grid = np.asarray(GRID, dtype=np.float32).astype(np.float64)
    for t in (4.0, 10.0):
        _, full, binding = reference(stage, BODY, t)
        assert_allclose(_points(out, BODY, t), grid + w * (full - grid), rtol=0,
                        atol=_atol(binding))
    assert_array_equal(_points(out, BODY, 4.0)[0], grid[0])  # weight 0: not moved


def test_additive_mode_adds_the_cage_displacement_to_the_animated_points():
    stage = shot(body_animated=True)
    su.bind(stage, CAGE, BODY, time=1)
    stage.GetPrimAtPath(BODY).GetAttribute("somigliana:mode").Set("additive")
    layer = Sdf.Layer.CreateAnonymous(".usda")
    su.deform_stage(stage, FRAMES, layer)
    out = composed(stage, layer)
    body = stage.GetPrimAtPath(BODY)
    for t in FRAMES:
        world, _, binding = reference(stage, BODY, t)
        own = _points(stage, BODY, t)
        want = own + _gf_vectors(body, world - binding.points, Usd.TimeCode(t))
        assert_allclose(_points(out, BODY, t), want, rtol=0, atol=_atol(binding))
    # At the bind pose the cage has not moved: the output is the prim's own animation.
    assert_allclose(_points(out, BODY, 1.0), _points(stage, BODY, 1.0), rtol=0,
                    atol=_atol(binding))
    assert np.abs(_points(stage, BODY, 10.0) - _points(stage, BODY, 1.0)).max() > 0.05


# --- several prims, parameters ------------------------------------------------------------

def test_several_prims_on_one_cage_and_progress_over_prims_and_frames():
    stage = shot()
    rng = np.random.default_rng(0)
    spray = UsdGeom.Points.Define(stage, "/World/Spray")
    set_points(spray.GetPointsAttr(), rng.uniform(-0.4, 0.4, size=(20, 3)) + [0.5, 0, 0])
    spray.GetWidthsAttr().Set([0.1] * 20)
    other = UsdGeom.Points.Define(stage, "/World/Other")   # other parameters: its own pass
    set_points(other.GetPointsAttr(), rng.uniform(-0.4, 0.4, size=(5, 3)) + [0.5, 0, 0])
    su.bind(stage, CAGE, [BODY, "/World/Spray"], time=1)
    su.bind(stage, CAGE, "/World/Other", time=1, poisson_ratio=0.1)
    layer = Sdf.Layer.CreateAnonymous(".usda")
    calls = []
    report = su.deform_stage(stage, FRAMES, layer,
                             progress=lambda done, total: calls.append((done, total)))
    assert report.prims == [Sdf.Path(BODY), Sdf.Path("/World/Spray"), Sdf.Path("/World/Other")]
    assert report.cages == [Sdf.Path(CAGE)] and report.n_points == len(GRID) + 25
    assert calls[-1] == (15, 15) and [d for d, _ in calls] == sorted(d for d, _ in calls)
    out = composed(stage, layer)
    for path, nu in ((BODY, 0.0), ("/World/Spray", 0.0), ("/World/Other", 0.1)):
        for t in FRAMES:
            _, local, binding = reference(stage, path, t, poisson_ratio=nu)
            assert_allclose(_points(out, path, t), local, rtol=0, atol=_atol(binding))
    # Points with widths: the extent is padded by half the width.
    got = np.asarray(UsdGeom.Points(out.GetPrimAtPath("/World/Spray")).GetExtentAttr().Get(4))
    P = _points(out, "/World/Spray", 4.0).astype(np.float32)
    # two float32 roundings apart (the bounds, then the padding), each within
    # FLOAT32_STORAGE of the magnitude
    assert_allclose(got, [P.min(0) - 0.05, P.max(0) + 0.05], rtol=0,
                    atol=2 * tol.FLOAT32_STORAGE * (float(np.abs(P).max()) + 0.05))


def test_prims_on_two_cages_are_each_deformed_by_their_own():
    stage = shot()
    v, f = cube(2.0)
    second = UsdGeom.Mesh.Define(stage, "/World/Second")
    second.GetFaceVertexCountsAttr().Set([3] * len(f))
    second.GetFaceVertexIndicesAttr().Set(f.ravel().tolist())
    for t, s in ((1, 1.0), (10, 2.0)):
        set_points(second.GetPointsAttr(), (v - 1.0) * [s, 1.0, 1.0] + [5.0, 0, 0], t)
    probe = UsdGeom.Points.Define(stage, "/World/Probe")
    set_points(probe.GetPointsAttr(), [[5.2, 0.1, -0.3], [4.7, -0.5, 0.6]])
    su.bind(stage, CAGE, BODY, time=1)
    su.bind(stage, "/World/Second", "/World/Probe", time=1, coordinates="meanValue")
    layer = Sdf.Layer.CreateAnonymous(".usda")
    report = su.deform_stage(stage, FRAMES, layer)
    assert report.cages == [Sdf.Path(CAGE), Sdf.Path("/World/Second")]
    out = composed(stage, layer)
    for path in (BODY, "/World/Probe"):
        for t in FRAMES:
            _, local, binding = reference(stage, path, t)
            assert_allclose(_points(out, path, t), local, rtol=0, atol=_atol(binding))
    # Mean value coordinates reproduce affine maps: the probe follows the stretch along x.
    assert_allclose(_points(out, "/World/Probe", 10.0)[:, 0] - 5.0, [0.4, -0.6],
                    atol=_atol(binding))


def test_animated_poisson_ratio_is_read_per_frame():
    stage = shot()
    su.bind(stage, CAGE, BODY, time=1)
    nu = stage.GetPrimAtPath(BODY).GetAttribute("somigliana:poissonRatio")
    nu.Set(0.0, 1)
    nu.Set(0.45, 10)
    layer = Sdf.Layer.CreateAnonymous(".usda")
    su.deform_stage(stage, FRAMES, layer)
    out = composed(stage, layer)
    for t in FRAMES[1:]:
        value = nu.Get(t)
        _, local, binding = reference(stage, BODY, t, poisson_ratio=value)
        other = 0.0 if value > 0.2 else 0.45
        _, fixed, _ = reference(stage, BODY, t, poisson_ratio=other)
        got = _points(out, BODY, t)
        assert_allclose(got, local, rtol=0, atol=_atol(binding, value))
        assert np.abs(got - fixed).max() > 100 * _atol(binding, value)


def test_overrides_win_over_authored_values():
    stage = shot()
    su.bind(stage, CAGE, BODY, time=1, poisson_ratio=0.1, bulge=0.0, blend=1.0)
    layer = Sdf.Layer.CreateAnonymous(".usda")
    su.deform_stage(stage, [4.0, 10.0], layer, poisson_ratio=0.45, bulge=0.5, blend=0.5)
    out = composed(stage, layer)
    for t in (4.0, 10.0):
        _, local, binding = reference(stage, BODY, t, poisson_ratio=0.45, bulge=0.5,
                                      blend=0.5)
        _, authored, _ = reference(stage, BODY, t, poisson_ratio=0.1)
        got = _points(out, BODY, t)
        assert_allclose(got, local, rtol=0, atol=_atol(binding, 0.45))
        assert np.abs(got - authored).max() > 100 * _atol(binding, 0.45)


# --- notes --------------------------------------------------------------------------------

def test_frames_outside_the_cage_animation_hold_its_end_pose_and_are_noted():
    stage = shot(body_animated=True)
    su.bind(stage, CAGE, BODY, time=1, coordinates="meanValue")
    layer = Sdf.Layer.CreateAnonymous(".usda")
    report = su.deform_stage(stage, [10.0, 11.0, 12.0], layer)
    cage_notes = report.notes[Sdf.Path(CAGE)]
    assert len(cage_notes) == 2 and all("USD holds the first or last value" in n
                                        for n in cage_notes)
    assert "2 of the frames (from 11 to 12)" in cage_notes[0]
    body_notes = report.notes[Sdf.Path(BODY)]
    assert any("points samples outside frames 10 to 12" in n for n in body_notes)
    out = composed(stage, layer)
    # the same pose, multiplied as two columns of one float32 product: BLAS may sum the
    # columns in other orders (CHUNK_ROUNDING); the cage's motion from 4 to 10 is ~0.5
    held = _points(out, BODY, 10.0)
    assert_allclose(_points(out, BODY, 12.0), held, rtol=0,
                    atol=tol.CHUNK_ROUNDING * max(1.0, np.abs(held).max()))


# --- refusals ------------------------------------------------------------------------------

def _remove_cage(stage):
    stage.RemovePrim(CAGE)


def _quad_cage(stage):
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(CAGE))
    mesh.GetFaceVertexCountsAttr().Set([4, 4, 4, 4, 4, 4])
    mesh.GetFaceVertexIndicesAttr().Set(list(range(8)) * 3)


def _renumbered_cage(stage):
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(CAGE))
    _, f = cube()
    mesh.GetFaceVertexIndicesAttr().Set(np.roll(f, 1, axis=0).ravel().tolist())


def _extra_cage_point(stage):
    attr = UsdGeom.Mesh(stage.GetPrimAtPath(CAGE)).GetPointsAttr()
    set_points(attr, np.vstack([np.asarray(attr.Get(4)), [[0, 0, 0]]]), 5)


def _nan_cage_point(stage):
    attr = UsdGeom.Mesh(stage.GetPrimAtPath(CAGE)).GetPointsAttr()
    p = np.asarray(attr.Get(4), dtype=np.float64)
    p[3, 1] = np.nan
    set_points(attr, p, 5)


def _fewer_body_points(stage):
    set_points(UsdGeom.Mesh(stage.GetPrimAtPath(BODY)).GetPointsAttr(), GRID[:-1])


def _animated_fewer_body_points(stage):
    attr = UsdGeom.Mesh(stage.GetPrimAtPath(BODY)).GetPointsAttr()
    set_points(attr, GRID, 1)
    set_points(attr, GRID[:-1], 7)


def _zero_scale_body(stage):
    scale = UsdGeom.Xformable(stage.GetPrimAtPath(BODY)).AddScaleOp()
    scale.Set(Gf.Vec3f(1, 1, 1), 1)
    scale.Set(Gf.Vec3f(1, 0, 1), 7)


def _bad_parameter(stage):
    attr = stage.GetPrimAtPath(BODY).GetAttribute("somigliana:blend")
    for t, value in ((1, 1.0), (2.5, 1.0), (4, 1.5)):
        attr.Set(value, t)


@pytest.mark.parametrize("damage, match", [
    (_remove_cage, f"{BODY}.*cage {CAGE} does not exist"),
    # quads are fan-triangulated now, so these (of another topology) no longer match the binding
    (_quad_cage, f"{BODY}.*cage {CAGE} topology changed since bind"),
    (_renumbered_cage, f"{BODY}.*cage {CAGE} topology changed since bind"),
    (_extra_cage_point, f"cage {CAGE} has 9 points at time 7, the binding of {BODY} has 8"),
    (_nan_cage_point, f"cage {CAGE} has non-finite points .* at time 7 \\(point 3"),
    (_fewer_body_points, f"{BODY} has 8 points .* the binding 9; rebind"),
    (_animated_fewer_body_points, f"{BODY} has 8 points at time 7, the binding 9"),
    (_zero_scale_body, f"{BODY} has a singular world transform at time 7"),
    (_bad_parameter, f"{BODY}.somigliana:blend at time 4 is 1.5"),
])
def test_bad_input_is_refused_naming_the_prim_before_anything_is_written(damage, match):
    stage = shot()
    su.bind(stage, CAGE, BODY, time=1, coordinates="meanValue")
    damage(stage)
    layer = Sdf.Layer.CreateAnonymous(".usda")
    with pytest.raises(ValueError, match=match):
        su.deform_stage(stage, FRAMES, layer)
    assert _is_empty(layer)


@pytest.mark.parametrize("kwargs, match", [
    ({"frames": "1:x"}, "invalid frame spec '1:x'"),
    ({"frames": []}, "frames is empty"),
    ({"prims": ["/World/Rig"]}, "/World/Rig does not have SomiglianaBindingAPI"),
    ({"prims": ["/World/Nope"]}, "/World/Nope does not exist"),
    ({"poisson_ratio": 0.5}, "poisson_ratio must be in"),
    ({"bulge": -1.0}, "bulge must be in"),
    ({"blend": 2.0}, "blend must be in"),
    ({"save_every": 0}, "save_every must be a positive int"),
    ({"progress": "yes"}, "progress must be"),
])
def test_bad_arguments_are_refused_naming_the_parameter(kwargs, match):
    stage = shot()
    su.bind(stage, CAGE, BODY, time=1, coordinates="meanValue")
    layer = Sdf.Layer.CreateAnonymous(".usda")
    args = {"frames": FRAMES}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        su.deform_stage(stage, args.pop("frames"), layer, **args)
    assert _is_empty(layer)


def test_a_stage_without_bindings_is_refused():
    with pytest.raises(ValueError, match="no prim with SomiglianaBindingAPI"):
        su.deform_stage(shot(), FRAMES, Sdf.Layer.CreateAnonymous(".usda"))


# --- frame specs -----------------------------------------------------------------------------

@pytest.mark.parametrize("spec, frames", [
    ("1001", [1001.0]),
    ("1001:1005", [1001.0, 1002.0, 1003.0, 1004.0, 1005.0]),
    ("1001:1010x3", [1001.0, 1004.0, 1007.0, 1010.0]),
    ("1001:1002x0.25", [1001.0, 1001.25, 1001.5, 1001.75, 1002.0]),
    ("5:3x-1", [3.0, 4.0, 5.0]),
    ("-5:-3", [-5.0, -4.0, -3.0]),
    ("1:2x0.1, 1.7", [round(1 + 0.1 * k, 9) for k in range(11)]),
    ("10, 1:3, 2", [1.0, 2.0, 3.0, 10.0]),
    ("-2.5", [-2.5]),
])
def test_parse_frames(spec, frames):
    assert su.parse_frames(spec) == frames


@pytest.mark.parametrize("spec, match", [
    ("", "is empty"),
    ("  ", "is empty"),
    ("1,,2", "has an empty part"),
    ("abc", "invalid frame spec 'abc'"),
    ("1:3x0", "invalid frame spec '1:3x0'"),
    ("1:3x-1", "invalid frame spec"),
    ("5:3", r"runs backwards; a reversed range needs a negative stride \(5:3x-1\)"),
    ("1, 10:5", "'10:5' runs backwards"),
    ("inf", "not a finite range"),
    ("1:1e12", "more than"),
    (1001, "must be a frame spec string"),
])
def test_parse_frames_refuses_bad_specs_naming_them(spec, match):
    with pytest.raises(ValueError, match=match):
        su.parse_frames(spec)


# --- files ----------------------------------------------------------------------------------

def _shot_file(folder: Path) -> Path:
    path = folder / "shot.usda"
    stage = Usd.Stage.CreateNew(str(path))
    shot(stage)
    stage.SetTimeCodesPerSecond(48)
    stage.SetFramesPerSecond(48)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    stage.GetRootLayer().Save()
    return path


def test_bind_file_and_deform_file_write_layers_that_open_on_their_own(tmp_path):
    shot_path = _shot_file(tmp_path)
    shot_bytes = shot_path.read_bytes()
    (tmp_path / "out").mkdir()
    bind_path = tmp_path / "out" / "bind.usda"
    bound = su.bind_file(shot_path, bind_path, CAGE, [BODY], time=1, coordinates="green")
    assert bound == [Sdf.Path(BODY)]
    assert shot_path.read_bytes() == shot_bytes
    bind_layer = Sdf.Layer.OpenAsAnonymous(str(bind_path))
    # the scene lies outside the binding's folder: named by its absolute path, so that the
    # binding can be published (copied) on its own
    assert list(bind_layer.subLayerPaths) == [os.path.abspath(shot_path).replace(os.sep, "/")]
    assert "usd_somigliana" in bind_layer.comment
    bind_stage = Usd.Stage.Open(str(bind_path))
    assert su.binding_status(bind_stage.GetPrimAtPath(BODY)) == []

    bind_bytes = bind_path.read_bytes()
    out_path = tmp_path / "out" / "deformed.usdc"
    report = su.deform_file(bind_path, out_path, "1:10x3")
    assert report.frames == [1.0, 4.0, 7.0, 10.0]
    assert shot_path.read_bytes() == shot_bytes and bind_path.read_bytes() == bind_bytes
    assert sorted(os.listdir(tmp_path / "out")) == ["bind.usda", "deformed.usdc"]

    layer = Sdf.Layer.OpenAsAnonymous(str(out_path))
    assert list(layer.subLayerPaths) == ["./bind.usda"]
    assert "usd_somigliana" in layer.comment and "4 frames" in layer.comment
    assert "overriding" not in layer.comment
    assert (layer.timeCodesPerSecond, layer.framesPerSecond) == (48, 48)
    assert (layer.startTimeCode, layer.endTimeCode) == (1, 10)
    assert layer.defaultPrim == "World"
    assert layer.GetPrimAtPath(BODY).specifier == Sdf.SpecifierOver
    out = Usd.Stage.Open(str(out_path))
    assert UsdGeom.GetStageUpAxis(out) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(out) == 0.01
    for t in report.frames:
        _, local, binding = reference(out, BODY, t)
        assert_allclose(_points(out, BODY, t), local, rtol=0, atol=_atol(binding))
    # Overrides only: no sublayer, the points samples alone.
    bare = tmp_path / "out" / "bare.usda"
    su.deform_file(bind_path, bare, [4.0], sublayer_input=False)
    bare_layer = Sdf.Layer.OpenAsAnonymous(str(bare))
    assert list(bare_layer.subLayerPaths) == []
    assert bare_layer.ListTimeSamplesForPath(f"{BODY}.points") == [4.0]


def test_save_every_writes_crate_batches_to_disk_during_the_run(tmp_path):
    shot_path = _shot_file(tmp_path)
    bind_path = tmp_path / "bind.usdc"
    su.bind_file(shot_path, bind_path, CAGE, [BODY], time=1, coordinates="meanValue")
    seen = []

    def progress(done, total):
        temp = [p for p in os.listdir(tmp_path) if p.startswith(".out.tmp-")]
        assert len(temp) == 1 and temp[0].endswith(".usdc")
        on_disk = Sdf.Layer.OpenAsAnonymous(str(tmp_path / temp[0]))
        seen.append(len(on_disk.ListTimeSamplesForPath(f"{BODY}.points")))

    su.deform_file(bind_path, tmp_path / "out.usdc", "1:5", save_every=2, progress=progress)
    # batches of 2 of the frames evaluated, 1 to 6 (6 feeds the velocity at 5): saved after
    # each
    assert seen == [2, 4, 5]
    out = Usd.Stage.Open(str(tmp_path / "out.usdc"))
    assert out.GetPrimAtPath(BODY).GetAttribute("points").GetTimeSamples() == [1, 2, 3, 4, 5]


def test_a_failure_leaves_no_file_and_an_existing_output_untouched(tmp_path):
    shot_path = _shot_file(tmp_path)
    bind_path = tmp_path / "bind.usda"
    su.bind_file(shot_path, bind_path, CAGE, [BODY], time=1, coordinates="meanValue")
    before = sorted(os.listdir(tmp_path))
    with pytest.raises(ValueError, match="/World/Rig does not have SomiglianaBindingAPI"):
        su.deform_file(bind_path, tmp_path / "out.usda", FRAMES, prims=["/World/Rig"])
    assert sorted(os.listdir(tmp_path)) == before
    existing = tmp_path / "old.usda"
    existing.write_text("#usda 1.0\n")
    with pytest.raises(ValueError, match="blend must be in"):
        su.deform_file(bind_path, existing, FRAMES, blend=3.0)
    assert existing.read_text() == "#usda 1.0\n"
    # A bind that fails (a point outside the cage, refused) leaves nothing either.
    shot_stage = Usd.Stage.Open(str(shot_path))
    UsdGeom.Points.Define(shot_stage, "/World/Far").GetPointsAttr().Set([(50, 0, 0)])
    shot_stage.GetRootLayer().Save()
    before = sorted(os.listdir(tmp_path))
    with pytest.raises(ValueError, match="/World/Far"):
        su.bind_file(shot_path, tmp_path / "bind2.usda", CAGE, ["/World/Far"], time=1,
                     outside="error")
    assert sorted(os.listdir(tmp_path)) == before


def test_bad_output_paths_are_refused_with_a_clear_message(tmp_path):
    shot_path = _shot_file(tmp_path)
    (tmp_path / "file.txt").write_text("x")
    cases = [
        (tmp_path / "missing" / "out.usda", "output folder .*missing does not exist"),
        (tmp_path / "file.txt" / "out.usda", "output folder .*file.txt does not exist"),
        (tmp_path / "out.usdz", "must end in .usda, .usdc or .usd"),
        (tmp_path / "out.abc", "must end in .usda, .usdc or .usd"),
        (shot_path, "is the input file"),
    ]
    for target, match in cases:
        with pytest.raises(ValueError, match=match):
            su.deform_file(shot_path, target, FRAMES)
    with pytest.raises(ValueError, match="input .*nope.usda does not exist"):
        su.deform_file(tmp_path / "nope.usda", tmp_path / "out.usda", FRAMES)
    assert not (tmp_path / "missing").exists()
    assert sorted(os.listdir(tmp_path)) == ["file.txt", "shot.usda"]


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0,
                    reason="root may write into read-only folders")
def test_an_unwritable_output_folder_is_refused(tmp_path):
    shot_path = _shot_file(tmp_path)
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        with pytest.raises(PermissionError, match="not writable"):
            su.deform_file(shot_path, locked / "out.usda", FRAMES)
    finally:
        locked.chmod(0o700)


def test_overrides_are_recorded_and_noted_where_they_do_not_apply(tmp_path):
    """A farm wrangler reading a baked layer sees which parameters the run overrode, and a
    green binding says that it ignores the Somigliana-only overrides."""
    shot_path = _shot_file(tmp_path)
    bind_path = tmp_path / "bind.usda"
    su.bind_file(shot_path, bind_path, CAGE, [BODY], time=1, coordinates="green")
    out_path = tmp_path / "deformed.usdc"
    report = su.deform_file(bind_path, out_path, "1:4", poisson_ratio=0.2, blend=0.5)
    comment = Sdf.Layer.OpenAsAnonymous(str(out_path)).comment
    assert "overriding poissonRatio=0.2, blend=0.5" in comment
    assert any("green coordinates ignore the poissonRatio, bulge and blend overrides" in line
               for line in report.lines())
    # a bad override is refused as a ValueError naming it, and nothing is written
    out_path.unlink()
    with pytest.raises(ValueError, match="poisson_ratio"):
        su.deform_file(bind_path, out_path, "1:4", poisson_ratio="0.3")
    assert not out_path.exists()


def test_binding_info_without_the_arrays_matches_the_binding():
    stage = shot()
    (binding,) = su.bind(stage, CAGE, [BODY], time=1).values()
    prim = stage.GetPrimAtPath(BODY)
    info = su.read_binding_info(prim)
    full, info2 = su.read_binding(prim, dtype=np.float32)
    assert info.coordinate_bytes(itemsize=4) == full.nbytes == binding.nbytes
    assert_allclose(info.rest_points, info2.rest_points, rtol=0, atol=0)
    assert info.cage_topology_hash == info2.cage_topology_hash
    with pytest.raises(ValueError, match="dtype must be numpy.float32 or numpy.float64"):
        su.read_binding(prim, dtype=np.float16)


def test_binding_problems_carry_their_kind():
    """The validators sort problems by kind; the kind travels with each message."""
    stage = shot()
    su.bind(stage, CAGE, [BODY], time=1)
    prim = stage.GetPrimAtPath(BODY)
    cage = UsdGeom.Mesh(stage.GetPrimAtPath(CAGE))
    faces = np.asarray(cage.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
    cage.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(   # same triangles, rotated
        np.ascontiguousarray(np.roll(faces, 1, axis=1).ravel(), dtype=np.int32)))
    (problem,) = su.binding_status(prim)
    assert problem.kind == "CageTopologyChanged" and "topology changed" in problem
    prim.GetAttribute("somigliana:restPoints").Set(Vt.Vec3fArray())
    assert {p.kind for p in su.binding_status(prim)} >= {"BindDataMissing"}


def test_stretch_primvars_are_baked_on_request(tmp_path):
    """For look development: per-point area and principal stretch, time sampled with the
    points, from the binding attribute or the deform option; 1 at the rest pose."""
    from usd_somigliana import demo
    from usd_somigliana.geometry.mesh import polygon_topology, stretch_measures

    scene = demo.write_demo_scene(tmp_path / "scene.usda", n_around=12, n_rows=8, n_rings=4,
                                  frames=8)
    bind = tmp_path / "bind.usdc"
    su.bind_file(scene, bind, demo.CAGE_PATH, [demo.LIMB_PATH])
    plain, stretched = tmp_path / "plain.usdc", tmp_path / "stretched.usdc"
    su.deform_file(bind, plain, "1:8")
    su.deform_file(bind, stretched, "1:8", stretch_primvars=True)
    names = ("primvars:somigliana:stretch", "primvars:somigliana:principalStretch")
    plain_stage = Usd.Stage.Open(str(plain))
    assert not any(plain_stage.GetPrimAtPath(demo.LIMB_PATH).HasAttribute(n) for n in names)
    stage = Usd.Stage.Open(str(stretched))
    limb = stage.GetPrimAtPath(demo.LIMB_PATH)
    mesh = UsdGeom.Mesh(limb)
    area, principal = (UsdGeom.PrimvarsAPI(limb).GetPrimvar(n.split(":", 1)[1]) for n in names)
    assert area.GetInterpolation() == UsdGeom.Tokens.vertex
    assert area.GetAttr().GetTimeSamples() == [float(t) for t in range(1, 9)]
    rest = np.asarray(mesh.GetPointsAttr().Get(1.0))      # frame 1 is the rest pose
    # The stretch measures amplify the points' errors by the size over the shortest edge.
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get())
    indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get())
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    nxt = np.concatenate([indices[1:], indices[:1]])
    nxt[np.cumsum(counts) - 1] = indices[starts]              # each polygon's closing edge
    shortest = float(np.linalg.norm(rest[nxt] - rest[indices], axis=1).min())
    size = float(np.ptp(rest, axis=0).max())
    # at rest the baked points are the float32 evaluation of the rest pose
    at_rest = tol.edge_measure(tol.FLOAT32_EVAL * size, shortest)
    assert_allclose(np.asarray(area.Get(1.0)), 1.0, rtol=0, atol=at_rest)
    assert_allclose(np.asarray(principal.Get(1.0)), 1.0, rtol=0, atol=at_rest)
    # At the bend, the values are the measures of the baked points against the rest.
    topo = polygon_topology(mesh.GetFaceVertexCountsAttr().Get(),
                            mesh.GetFaceVertexIndicesAttr().Get(), len(rest))
    bent = np.asarray(mesh.GetPointsAttr().Get(4.0), dtype=np.float64)
    want_area, want_principal = stretch_measures(rest.astype(np.float64), bent, topo)
    # measured here from the stored float32 points, there from the evaluated ones
    stored = tol.edge_measure(tol.FLOAT32_STORAGE * float(np.abs(bent).max()), shortest)
    assert_allclose(np.asarray(area.Get(4.0)), want_area, rtol=stored + tol.FLOAT32_STORAGE)
    assert_allclose(np.asarray(principal.Get(4.0)), want_principal,
                    rtol=stored + tol.FLOAT32_STORAGE)
    assert np.abs(np.asarray(principal.Get(4.0)) - 1.0).max() > tol.VISIBLE_EFFECT
    # The binding attribute asks for them too.
    shot = Usd.Stage.Open(str(bind))
    shot.GetPrimAtPath(demo.LIMB_PATH).GetAttribute("somigliana:stretchPrimvars").Set(True)
    out = Sdf.Layer.CreateAnonymous()
    su.deform_stage(shot, "1:2", out)
    assert out.GetAttributeAtPath(f"{demo.LIMB_PATH}.primvars:somigliana:stretch") is not None
