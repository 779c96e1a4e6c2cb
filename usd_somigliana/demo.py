"""The built-in demo scene: a limb in a hexagonal cage that bends at the elbow and twists.

This module owns the scene that ``usdsomigliana demo`` writes and that the examples and tests
fall back to when no asset is given:

- :func:`limb_mesh`: a limb-like closed surface along +x (a rounded bar with a biceps and a
  forearm swelling), with faceVarying UVs (``st``) and vertex normals, a few thousand points;
- :func:`limb_cage`: a closed, outward hexagonal tube of triangles around it (42 points, 80
  triangles by default);
- :func:`pose_points`: the pose applied to the cage, a bend of the middle of the limb about +z
  (an elbow raising the forearm) and a twist about the limb's axis growing towards its end;
- :func:`demo_animation`: 48 frames of that pose, bend and twist out of phase;
- :func:`write_demo_scene` and :func:`run_demo`: the USD files (``scene.usda``, then
  ``bind.usdc`` and ``deformed.usdc`` through :func:`usd_somigliana.usd.bind_file` and
  :func:`usd_somigliana.usd.deform_file`).

The geometry functions are numpy only; pxr is imported by the two writers when they run, so
``import usd_somigliana.demo`` imports no USD.
"""

from __future__ import annotations

import math
import time as _time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .geometry.mesh import polygon_topology, vertex_normals
from .util.atomic import write_atomically

__all__ = [
    "DemoResult",
    "LimbMesh",
    "demo_animation",
    "limb_cage",
    "limb_mesh",
    "pose_points",
    "run_demo",
    "write_demo_scene",
]

#: The limb lies along +x between these abscissae; the cage encloses [CAGE_X0, CAGE_X1].
LIMB_X0, LIMB_X1 = 0.2, 3.8
CAGE_X0, CAGE_X1 = -0.1, 4.1
#: Limb radius before the swellings; the hexagonal cage's circumradius (inradius 0.69) leaves
#: at least 0.11 between the thickest part of the limb (0.58) and the cage.
LIMB_RADIUS = 0.5
CAGE_RADIUS = 0.8
#: The elbow: the bend is spread over [ELBOW_A, ELBOW_B] (a smoothstep of the bend angle).
ELBOW_A, ELBOW_B = 0.9, 3.1

#: Paths in the demo scene.
ROOT_PATH = "/World"
LIMB_PATH = "/World/Limb"
CAGE_PATH = "/World/Cage"


def _check_int(value, name: str, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise ValueError(f"{name} must be an integer >= {lo}; got {value!r}")
    return int(value)


# --- geometry ----------------------------------------------------------------------------

@dataclass(frozen=True)
class LimbMesh:
    """A polygon mesh with faceVarying UVs and vertex normals (arrays as USD stores them).

    Attributes
    ----------
    points : (N, 3) float64 array
    face_vertex_counts : (M,) int32 array
        3 (the fans at the two tips) or 4.
    face_vertex_indices : (sum(face_vertex_counts),) int32 array
        Counter-clockwise seen from outside (USD's rightHanded orientation).
    normals : (N, 3) float64 array
        Unit, outward, area-weighted vertex normals.
    st : (S, 2) float64 array
        UV values in [0, 1]^2; the seam and the tips have their own values.
    st_indices : (sum(face_vertex_counts),) int32 array
        The UV value of each face corner (faceVarying interpolation).
    """

    points: np.ndarray
    face_vertex_counts: np.ndarray
    face_vertex_indices: np.ndarray
    normals: np.ndarray
    st: np.ndarray
    st_indices: np.ndarray


def _radius(x: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Limb radius at abscissa x (profile parameter s in [0, 1]): a rounded bar (superellipse
    ends) with a biceps swelling near the shoulder and a smaller one on the forearm."""
    bar = np.clip(1.0 - np.abs(2.0 * s - 1.0) ** 4, 0.0, 1.0) ** 0.25
    swell = (1.0 + 0.16 * np.exp(-((x - 1.25) / 0.45) ** 2)
             + 0.08 * np.exp(-((x - 2.85) / 0.5) ** 2))
    return LIMB_RADIUS * bar * swell


def limb_mesh(n_around: int = 64, n_rows: int = 50) -> LimbMesh:
    """The demo's limb: a closed surface of revolution along +x with UVs and normals.

    Parameters
    ----------
    n_around : int >= 3, default 64
        Points per ring around the axis.
    n_rows : int >= 3, default 50
        Profile intervals from tip to tip (rows are denser near the tips); the mesh has
        ``(n_rows - 1) * n_around + 2`` points, 3,138 by default.

    Returns
    -------
    LimbMesh

    Raises
    ------
    ValueError
        If ``n_around`` or ``n_rows`` is not an integer >= 3.

    Examples
    --------
    >>> mesh = limb_mesh(8, 4)
    >>> mesh.points.shape, int(mesh.face_vertex_counts.sum()) == mesh.face_vertex_indices.size
    ((26, 3), True)
    """
    n = _check_int(n_around, "n_around", 3)
    k = _check_int(n_rows, "n_rows", 3)
    s = 0.5 * (1.0 - np.cos(np.pi * np.arange(k + 1) / k))       # rows, denser at the tips
    x = LIMB_X0 + (LIMB_X1 - LIMB_X0) * s
    r = _radius(x, s)
    alpha = 2.0 * np.pi * np.arange(n) / n
    ring_x = np.repeat(x[1:-1], n)
    ring_r = np.repeat(r[1:-1], n)
    ring_a = np.tile(alpha, k - 1)
    points = np.vstack([
        [[x[0], 0.0, 0.0]],
        np.c_[ring_x, ring_r * np.cos(ring_a), ring_r * np.sin(ring_a)],
        [[x[-1], 0.0, 0.0]],
    ])
    tip0, tip1 = 0, len(points) - 1

    def vid(row, col):  # row in 1..k-1, col taken modulo n
        return 1 + (row - 1) * n + np.mod(col, n)

    def uv_id(row, col):  # rows 0..k, cols 0..n (the seam column n duplicates column 0)
        return row * (n + 1) + col

    cols = np.arange(n)
    quads, quad_uv = [], []
    for row in range(1, k - 1):
        quads.append(np.c_[vid(row, cols), vid(row, cols + 1), vid(row + 1, cols + 1),
                           vid(row + 1, cols)])
        quad_uv.append(np.c_[uv_id(row, cols), uv_id(row, cols + 1), uv_id(row + 1, cols + 1),
                             uv_id(row + 1, cols)])
    fan0 = np.c_[np.full(n, tip0), vid(1, cols + 1), vid(1, cols)]
    fan0_uv = np.c_[uv_id(0, cols), uv_id(1, cols + 1), uv_id(1, cols)]
    fan1 = np.c_[np.full(n, tip1), vid(k - 1, cols), vid(k - 1, cols + 1)]
    fan1_uv = np.c_[uv_id(k, cols), uv_id(k - 1, cols), uv_id(k - 1, cols + 1)]
    quads = np.vstack(quads)
    quad_uv = np.vstack(quad_uv)
    counts = np.r_[np.full(n, 3), np.full(len(quads), 4), np.full(n, 3)].astype(np.int32)
    indices = np.r_[fan0.ravel(), quads.ravel(), fan1.ravel()].astype(np.int32)
    st_indices = np.r_[fan0_uv.ravel(), quad_uv.ravel(), fan1_uv.ravel()].astype(np.int32)

    u = np.arange(n + 1) / n
    st = np.c_[np.tile(u, k + 1), np.repeat(s, n + 1)]
    # A tip's value of column j sits between the columns of its fan triangle.
    st[: n + 1, 0] += 0.5 / n
    st[-(n + 1):, 0] += 0.5 / n
    st[:, 0] = np.minimum(st[:, 0], 1.0)

    triangles = np.vstack([fan0, quads[:, [0, 1, 2]], quads[:, [0, 2, 3]], fan1])
    topology = polygon_topology(np.full(len(triangles), 3), triangles, len(points))
    return LimbMesh(points=points, face_vertex_counts=counts, face_vertex_indices=indices,
                    normals=vertex_normals(points, topology), st=st, st_indices=st_indices)


def limb_cage(n_rings: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """The demo's cage: a closed hexagonal tube of triangles around :func:`limb_mesh`.

    Parameters
    ----------
    n_rings : int >= 2, default 7
        Hexagonal rings along +x from x = -0.1 to 4.1 (more rings follow the bend more
        closely); ``6 n_rings`` points and ``12 (n_rings - 1) + 8`` triangles (42 and 80).

    Returns
    -------
    points : (6 n_rings, 3) float64 array
    faces : (12 (n_rings - 1) + 8, 3) int64 array
        Counter-clockwise seen from outside: a closed, outward 2-manifold.

    Raises
    ------
    ValueError
        If ``n_rings`` is not an integer >= 2.

    Examples
    --------
    >>> from usd_somigliana import validate_cage
    >>> cage = validate_cage(*limb_cage())
    >>> cage.n_vertices, cage.n_faces
    (42, 80)
    """
    rings = _check_int(n_rings, "n_rings", 2)
    x = np.linspace(CAGE_X0, CAGE_X1, rings)
    beta = 2.0 * np.pi * np.arange(6) / 6 + np.pi / 6    # a flat side facing -y (the elbow)
    points = np.c_[np.repeat(x, 6), np.tile(CAGE_RADIUS * np.cos(beta), rings),
                   np.tile(CAGE_RADIUS * np.sin(beta), rings)]
    m = np.arange(6)
    faces = []
    for ring in range(rings - 1):
        a, b = 6 * ring + m, 6 * ring + (m + 1) % 6
        c, d = b + 6, a + 6
        faces += [np.c_[a, b, c], np.c_[a, c, d]]
    first, last = 0, 6 * (rings - 1)
    fan = np.arange(1, 5)
    faces.append(np.c_[np.full(4, first), fan + 1, fan])            # outward -x
    faces.append(np.c_[np.full(4, last), last + fan, last + fan + 1])  # outward +x
    return points, np.vstack(faces).astype(np.int64)


def pose_points(points, bend: float, twist: float) -> np.ndarray:
    """Bend and twist points of the demo scene (rest pose: the limb along +x).

    The limb's axis (the x axis) becomes a planar curve whose tangent turns about +z by
    ``bend * smoothstep((x - 0.9) / 2.2)``; each cross-section is carried along rigidly and
    turned about the tangent by ``twist * (x - x0) / (x1 - x0)`` (x0, x1 the cage's ends). So
    the shoulder end stays put, the elbow bends, the forearm rises and twists.

    Parameters
    ----------
    points : (N, 3) float array
        Rest positions.
    bend : float in [-pi/2, pi/2]
        Total bend angle in radians (positive raises the forearm towards +y).
    twist : float in [-pi, pi]
        Twist angle at the far end, in radians (right-handed about +x).

    Returns
    -------
    (N, 3) float64 array

    Raises
    ------
    ValueError
        If ``points`` is not (N, 3) finite or an angle is out of range.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or not np.all(np.isfinite(p)):
        raise ValueError(f"points must be (N, 3) finite floats; got shape {p.shape}")
    for value, name, limit in ((bend, "bend", math.pi / 2), (twist, "twist", math.pi)):
        if not (isinstance(value, (int, float, np.number)) and abs(float(value)) <= limit):
            raise ValueError(f"{name} must be a float in [-{limit:g}, {limit:g}]; "
                             f"got {value!r}")
    grid = np.linspace(min(CAGE_X0, p[:, 0].min()), max(CAGE_X1, p[:, 0].max()), 4001)
    phi_grid = float(bend) * _smoothstep((grid - ELBOW_A) / (ELBOW_B - ELBOW_A))
    # Centre line: integral of the unit tangent (cos phi, sin phi), trapezoid on a fine grid.
    step = np.diff(grid)
    cx = np.r_[0.0, np.cumsum(0.5 * step * (np.cos(phi_grid[1:]) + np.cos(phi_grid[:-1])))]
    cy = np.r_[0.0, np.cumsum(0.5 * step * (np.sin(phi_grid[1:]) + np.sin(phi_grid[:-1])))]
    cx += grid[0]
    x = p[:, 0]
    phi = float(bend) * _smoothstep((x - ELBOW_A) / (ELBOW_B - ELBOW_A))
    psi = float(twist) * np.clip((x - CAGE_X0) / (CAGE_X1 - CAGE_X0), 0.0, 1.0)
    y = p[:, 1] * np.cos(psi) - p[:, 2] * np.sin(psi)
    z = p[:, 1] * np.sin(psi) + p[:, 2] * np.cos(psi)
    # Normal of the centre line: the tangent turned by +90 degrees about z.
    return np.c_[np.interp(x, grid, cx) - y * np.sin(phi),
                 np.interp(x, grid, cy) + y * np.cos(phi),
                 z]


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def demo_animation(rest_points, frames: int = 48, *, bend: float = math.radians(75),
                   twist: float = math.radians(60)) -> tuple[np.ndarray, np.ndarray]:
    """The demo's cage animation: ``frames`` poses from the rest pose back to it.

    Frame ``t = 1 .. frames`` (u = (t - 1) / (frames - 1)) bends by
    ``bend (1 - cos 2 pi u) / 2`` (out and back) and twists by ``twist sin 2 pi u`` (one way,
    then the other), so the first and the last frame are the rest pose.

    Parameters
    ----------
    rest_points : (V, 3) float array
        The rest cage (any points of the scene, in fact).
    frames : int >= 2, default 48
    bend : float in [-pi/2, pi/2], default 75 degrees
    twist : float in [-pi, pi], default 60 degrees

    Returns
    -------
    times : (frames,) float64 array
        The time codes 1, 2, ..., frames.
    points : (frames, V, 3) float64 array

    Raises
    ------
    ValueError
        If ``frames`` is not an integer >= 2, or as :func:`pose_points`.
    """
    count = _check_int(frames, "frames", 2)
    times = np.arange(1, count + 1, dtype=np.float64)
    u = (times - 1.0) / (count - 1)
    poses = np.stack([pose_points(rest_points, bend * 0.5 * (1.0 - math.cos(2 * math.pi * w)),
                                  twist * math.sin(2 * math.pi * w)) for w in u])
    return times, poses


# --- files -------------------------------------------------------------------------------

def write_demo_scene(path, *, n_around: int = 64, n_rows: int = 50, n_rings: int = 7,
                     frames: int = 48) -> Path:
    """Write the demo's input scene: the limb and its animated cage, no binding.

    The stage (up axis Y, 1 unit = 0.1 m, time codes 1..frames at 24 fps, defaultPrim
    ``/World``) holds ``/World/Limb``, a Mesh with ``primvars:st`` (faceVarying, indexed),
    vertex ``normals``, ``extent`` and a display colour, and ``/World/Cage``, a guide-purpose
    Mesh of triangles whose ``points`` hold the rest pose at the default time and one time
    sample per frame (:func:`demo_animation`).

    Parameters
    ----------
    path : str or os.PathLike
        The file to write (``.usda`` or ``.usdc``); written to a temporary file and moved
        into place.
    n_around, n_rows : int >= 3, optional
        The limb's resolution (:func:`limb_mesh`).
    n_rings : int >= 2, optional
        The cage's resolution (:func:`limb_cage`).
    frames : int >= 2, optional
        Frames of animation.

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    ValueError
        If a resolution is out of range or the extension is not one USD writes.
    OSError
        If the file cannot be written.
    """
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    path = Path(path)
    if path.suffix not in (".usda", ".usdc", ".usd"):
        raise ValueError(f"path must end in .usda, .usdc or .usd; got {str(path)!r}")
    mesh = limb_mesh(n_around, n_rows)
    cage_points, cage_faces = limb_cage(n_rings)
    times, poses = demo_animation(cage_points, frames)

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.1)
    stage.SetStartTimeCode(float(times[0]))
    stage.SetEndTimeCode(float(times[-1]))
    stage.SetTimeCodesPerSecond(24.0)
    stage.SetFramesPerSecond(24.0)
    root = UsdGeom.Xform.Define(stage, ROOT_PATH)
    stage.SetDefaultPrim(root.GetPrim())
    stage.GetRootLayer().comment = ("usd_somigliana demo scene: a limb in a hexagonal cage "
                                    "that bends and twists (usdsomigliana demo)")

    limb = UsdGeom.Mesh.Define(stage, LIMB_PATH)
    limb.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(mesh.points.astype(np.float32)))
    limb.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(mesh.face_vertex_counts))
    limb.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(mesh.face_vertex_indices))
    limb.GetNormalsAttr().Set(Vt.Vec3fArray.FromNumpy(mesh.normals.astype(np.float32)))
    limb.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    limb.GetSubdivisionSchemeAttr().Set(UsdGeom.Tokens.none)  # authored normals are used
    limb.GetExtentAttr().Set(UsdGeom.PointBased.ComputeExtent(limb.GetPointsAttr().Get()))
    limb.GetDisplayColorAttr().Set([Gf.Vec3f(0.85, 0.62, 0.5)])
    st = UsdGeom.PrimvarsAPI(limb).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                 UsdGeom.Tokens.faceVarying)
    st.Set(Vt.Vec2fArray.FromNumpy(mesh.st.astype(np.float32)))
    st.SetIndices(Vt.IntArray.FromNumpy(mesh.st_indices))

    cage = UsdGeom.Mesh.Define(stage, CAGE_PATH)
    cage.GetFaceVertexCountsAttr().Set(Vt.IntArray([3] * len(cage_faces)))
    cage.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(cage_faces.astype(np.int32)))
    cage.GetSubdivisionSchemeAttr().Set(UsdGeom.Tokens.none)
    cage.GetPurposeAttr().Set(UsdGeom.Tokens.guide)
    cage.GetDoubleSidedAttr().Set(True)
    cage.GetDisplayColorAttr().Set([Gf.Vec3f(0.2, 0.5, 0.9)])
    cage.GetDisplayOpacityAttr().Set([0.25])
    points = cage.GetPointsAttr()
    points.Set(Vt.Vec3fArray.FromNumpy(cage_points.astype(np.float32)))
    extent = cage.GetExtentAttr()
    extent.Set(UsdGeom.PointBased.ComputeExtent(points.Get()))
    for t, pose in zip(times, poses):
        value = Vt.Vec3fArray.FromNumpy(pose.astype(np.float32))
        points.Set(value, float(t))
        extent.Set(UsdGeom.PointBased.ComputeExtent(value), float(t))

    write_atomically(path, lambda tmp: _export(stage.GetRootLayer(), tmp))
    return path


def _export(layer, path: str) -> None:
    if not layer.Export(path):
        raise OSError(f"USD could not write {path}")


@dataclass
class DemoResult:
    """What :func:`run_demo` wrote.

    Attributes
    ----------
    scene, bind, deformed : pathlib.Path
        ``scene.usda`` (input), ``bind.usdc`` (binding over the scene), ``deformed.usdc``
        (points time samples over the binding).
    bound_prims : list of str
        The bound prim paths.
    n_points : int
        Bound points.
    n_frames : int
        Frames deformed.
    seconds : dict of str to float
        Wall-clock time of each step ("scene", "bind", "deform").
    notes : list of str
        The deformation report's notes, as ``"<prim path>: <note>"``.
    """

    scene: Path
    bind: Path
    deformed: Path
    bound_prims: list
    n_points: int
    n_frames: int
    seconds: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)


def run_demo(outdir="somigliana_demo", *, n_around: int = 64, n_rows: int = 50,
             n_rings: int = 7, frames: int = 48, poisson_ratio: float | None = None,
             bulge: float | None = 0.5,
             progress: bool | Callable[[int, int], None] | None = None) -> DemoResult:
    """Write the demo scene, bind the limb to the cage and deform it over every frame.

    Parameters
    ----------
    outdir : str or os.PathLike, default "somigliana_demo"
        Created if needed; ``scene.usda``, ``bind.usdc`` and ``deformed.usdc`` are written
        into it (each through a temporary file, so a failure leaves no partial file).
    n_around, n_rows, n_rings, frames : int, optional
        The resolution and length of the scene (:func:`write_demo_scene`).
    poisson_ratio : float in (-1, 0.5), optional
        Authored on the binding (default: the schema fallback 0).
    bulge : float >= 0, default 0.5
        Authored on the binding; the elbow bulges a little when it bends.
    progress : bool or callable(done, total), optional
        Passed to the bind and the deformation.

    Returns
    -------
    DemoResult

    Raises
    ------
    ValueError
        If an argument is out of range.
    OSError
        If a file cannot be written.
    """
    from .usd import bind_file, deform_file

    out = Path(outdir)
    if out.exists() and not out.is_dir():
        raise OSError(f"{out} exists and is not a folder")
    seconds = {}
    start = _time.perf_counter()
    scene = write_demo_scene(out / "scene.usda", n_around=n_around, n_rows=n_rows,
                             n_rings=n_rings, frames=frames)
    seconds["scene"] = _time.perf_counter() - start

    start = _time.perf_counter()
    bound = bind_file(scene, out / "bind.usdc", CAGE_PATH, [LIMB_PATH],
                      poisson_ratio=poisson_ratio, bulge=bulge, progress=progress)
    seconds["bind"] = _time.perf_counter() - start

    start = _time.perf_counter()
    report = deform_file(out / "bind.usdc", out / "deformed.usdc",
                         [float(t) for t in range(1, frames + 1)], progress=progress)
    seconds["deform"] = _time.perf_counter() - start
    return DemoResult(scene=scene, bind=out / "bind.usdc", deformed=out / "deformed.usdc",
                      bound_prims=[str(p) for p in bound], n_points=report.n_points,
                      n_frames=len(report.frames), seconds=seconds, notes=report.lines())
