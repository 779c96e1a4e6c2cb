"""Small USD scenes the tests share: the animated rig (:func:`shot`) and stage composition."""

from __future__ import annotations

import numpy as np
from cages import cube
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

__all__ = ["BODY", "CAGE", "COUNTS", "GRID", "INDICES", "composed", "set_points", "shot"]

CAGE = "/World/Rig/Cage"
BODY = "/World/Body"

#: A small bumpy grid of 3 x 3 points, 3 quads and 2 triangles, inside the cage at time 1.
GRID = np.array([[x, y, 0.25 * x * x - 0.3 * y * y + 0.1 * x * y]
                  for y in (-0.5, 0.0, 0.5) for x in (-0.6, 0.0, 0.6)])
COUNTS = [4, 4, 4, 3, 3]
INDICES = [0, 1, 4, 3, 1, 2, 5, 4, 3, 4, 7, 6, 4, 5, 8, 4, 8, 7]


def set_points(attr, points, time=None):
    time = Usd.TimeCode.Default() if time is None else time
    attr.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(points, dtype=np.float32)), time)


def shot(stage=None, *, body_animated=False):
    """/World/Rig (animated translate and rotation) / Cage: the cube [-1, 1]^3 in triangles,
    with its own animated scale and animated points (samples at 1, 4, 10: the top twists and
    stretches, a corner is pulled out); /World/Body: the bumpy grid, with its own animated transform (and, with
    ``body_animated``, animated points). Bound nothing yet; frames 1 to 10."""
    stage = stage or Usd.Stage.CreateInMemory()
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(10)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    rig = UsdGeom.Xform.Define(stage, "/World/Rig")
    translate = rig.AddTranslateOp()
    translate.Set(Gf.Vec3d(0.5, 0, 0), 1)
    translate.Set(Gf.Vec3d(2, 1, -0.5), 10)
    rotate = rig.AddRotateXYZOp()
    rotate.Set(Gf.Vec3f(0, 0, 0), 1)
    rotate.Set(Gf.Vec3f(10, 30, 20), 10)
    v, f = cube(2.0)
    v = v - 1.0
    cage = UsdGeom.Mesh.Define(stage, CAGE)
    cage.GetFaceVertexCountsAttr().Set([3] * len(f))
    cage.GetFaceVertexIndicesAttr().Set(f.ravel().tolist())
    top = v[:, 2] > 0
    for t, twist, stretch, pull in ((1, 0.0, 1.0, 0.0), (4, 25.0, 1.2, 0.0),
                                    (10, -30.0, 1.5, 0.3)):
        c, s = np.cos(np.radians(twist)), np.sin(np.radians(twist))
        w = v.copy()
        w[top, :2] = w[top, :2] @ np.array([[c, s], [-s, c]])
        w[top, 2] *= stretch
        w[7] += pull
        set_points(cage.GetPointsAttr(), w, t)
    scale = cage.AddScaleOp()
    scale.Set(Gf.Vec3f(1, 1, 1), 1)
    scale.Set(Gf.Vec3f(1.3, 1, 0.8), 10)
    body = UsdGeom.Mesh.Define(stage, BODY)
    body.GetFaceVertexCountsAttr().Set(COUNTS)
    body.GetFaceVertexIndicesAttr().Set(INDICES)
    set_points(body.GetPointsAttr(), GRID)
    if body_animated:
        for t in (1, 5, 10):
            set_points(body.GetPointsAttr(), GRID * [1.0, 1.0, 1.0 + 0.1 * (t - 1)], t)
    move = body.AddTranslateOp()
    move.Set(Gf.Vec3d(0.5, 0, 0), 1)
    move.Set(Gf.Vec3d(1, 0.5, 0), 10)
    turn = body.AddRotateZOp()
    turn.Set(0.0, 1)
    turn.Set(45.0, 10)
    UsdGeom.PrimvarsAPI(body).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                             UsdGeom.Tokens.vertex).Set(
        Vt.Vec2fArray.FromNumpy(GRID[:, :2].astype(np.float32)))
    return stage


def composed(stage, layer):
    """A stage with ``layer`` sublayered over the stage's root layer."""
    root = Sdf.Layer.CreateAnonymous(".usda")
    root.subLayerPaths = [layer.identifier, stage.GetRootLayer().identifier]
    return Usd.Stage.Open(root)
