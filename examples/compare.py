"""Compare mean value, Green and Somigliana coordinates on one posed cage, side by side.

Binds one scene (the built-in demo limb, or the garment asset with ``--data``) with the three
kinds of coordinates, deforms it with the same posed cage, and renders a PNG: the rest pose,
mean value, Green, then Somigliana with two Poisson ratios, bulge off and on. Faces are
coloured by their area change relative to the whole mesh's (blue shrinks, red grows more
than the mesh); titles give the volume change of closed meshes, else the area change.

    python examples/compare.py                         # docs/compare.png from the demo limb
    python examples/compare.py --data ../shared/data/clothing -o garment.png

Needs matplotlib (``pip install usd_somigliana[examples]``); without it the script says so
and exits 0 without writing anything.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from usd_somigliana import deform, green_coordinates, mean_value_coordinates, somigliana_coordinates
from usd_somigliana.util.atomic import write_atomically

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _scenes import load_scene

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "docs" / "compare.png"

#: Camera elevation and azimuth in degrees (y up): nearly along -z, onto the bend plane.
VIEW = (20.0, -25.0)

#: Somigliana variants: (Poisson ratio, bulge).
VARIANTS = [(0.0, 0.0), (0.3, 0.0), (0.0, 3.0), (0.3, 3.0)]


def area_vectors(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    p0, p1, p2 = (points[triangles[:, i]] for i in range(3))
    return 0.5 * np.cross(p1 - p0, p2 - p0)


def volume(points: np.ndarray, triangles: np.ndarray) -> float:
    p0, p1, p2 = (points[triangles[:, i]] for i in range(3))
    return float(np.einsum("ij,ij->i", p0, np.cross(p1, p2)).sum() / 6.0)


def deformations(scene):
    """[(title, deformed points)] for every panel, with the bind and deform times."""
    cage = (scene.cage_points, scene.cage_faces)
    start = time.perf_counter()
    mvc = mean_value_coordinates(*cage, scene.points)
    green = green_coordinates(*cage, scene.points)
    som = somigliana_coordinates(*cage, scene.points)
    bind_seconds = time.perf_counter() - start
    start = time.perf_counter()
    panels = [("rest pose", scene.points),
              ("mean value", deform(mvc, scene.posed_cage)),
              ("Green", deform(green, scene.posed_cage))]
    for nu, gamma in VARIANTS:
        title = f"Somigliana  \u03bd={nu:g}" + (f", bulge \u03b3={gamma:g}" if gamma else "")
        panels.append((title, deform(som, scene.posed_cage, poisson_ratio=nu, bulge=gamma)))
    return panels, bind_seconds, time.perf_counter() - start


def camera(elevation: float, azimuth: float) -> np.ndarray:
    """Rotation taking world points (y up) to camera space (x right, y up, z to the viewer)."""
    a, e = np.radians(azimuth), np.radians(elevation)
    turn = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    tilt = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(e), -np.sin(e)], [0.0, np.sin(e), np.cos(e)]])
    return tilt @ turn


def render(scene, panels, out: Path) -> None:
    """Orthographic views drawn back to front (painter's algorithm) with 2D polygons."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import cm, colors
    from matplotlib.collections import LineCollection, PolyCollection

    view = camera(*VIEW)
    rest_area = np.linalg.norm(area_vectors(scene.points, scene.triangles), axis=1)
    rest_volume = volume(scene.points, scene.triangles) if scene.closed else None
    norm = colors.Normalize(-1.0, 1.0)
    cmap = matplotlib.colormaps["coolwarm"]
    light = np.array([-0.3, 0.6, 0.75]) / np.linalg.norm([-0.3, 0.6, 0.75])
    faces = scene.cage_faces
    edges = np.unique(np.sort(np.vstack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]),
                              axis=1), axis=0)
    screen = np.vstack([p for _, p in panels] + [scene.cage_points, scene.posed_cage]) @ view.T
    lo, hi = screen[:, :2].min(0), screen[:, :2].max(0)
    pad = 0.04 * (hi - lo).max()

    fig, axes = plt.subplots(2, 4, figsize=(16, 7.6), dpi=110)
    slots = [axes[0, 0], axes[0, 1], axes[0, 2]] + list(axes[1])
    for ax, (title, points) in zip(slots, panels):
        cam = points @ view.T
        area = area_vectors(cam, scene.triangles)
        size = np.linalg.norm(area, axis=1)
        # Area change of each face relative to the whole mesh's: local distortion only.
        change = np.log2(np.maximum(size, 1e-300) / np.maximum(rest_area, 1e-300)
                         * rest_area.sum() / size.sum())
        shade = 0.45 + 0.55 * np.abs(area @ light) / np.maximum(size, 1e-300)
        rgba = cmap(norm(change))
        rgba[:, :3] *= shade[:, None]
        order = np.argsort(cam[scene.triangles, 2].mean(1))      # far to near
        ax.add_collection(PolyCollection(cam[scene.triangles[order]][:, :, :2],
                                         facecolors=rgba[order], edgecolors="none",
                                         antialiased=False))
        cage = (scene.cage_points if title == "rest pose" else scene.posed_cage) @ view.T
        ax.add_collection(LineCollection(cage[edges][:, :, :2], colors=[(0.1, 0.2, 0.5, 0.45)],
                                         linewidths=0.7))
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
        ax.set_aspect("equal")
        ax.set_axis_off()
        if title != "rest pose":
            if rest_volume is not None:
                title += (f"\nvolume {100 * (volume(points, scene.triangles) / rest_volume - 1):+.1f}%")
            else:
                title += (f"\narea {100 * (size.sum() / rest_area.sum() - 1):+.1f}%, faces "
                          f"\u00b1{100 * np.mean(np.abs(2 ** change - 1)):.1f}% around it")
        ax.set_title(title, fontsize=11)
    key = axes[0, 3]
    key.set_axis_off()
    key.text(0.05, 0.75, f"{scene.name}: {len(scene.points):,} points\n"
             f"cage: {len(scene.cage_points)} points, {len(scene.cage_faces)} triangles\n"
             f"the same posed cage in every panel", fontsize=11, transform=key.transAxes)
    bar = key.inset_axes([0.05, 0.4, 0.85, 0.08])
    fig.colorbar(cm.ScalarMappable(norm=norm, cmap=cmap), cax=bar, orientation="horizontal",
                 label="face area change over the mesh's, log2")
    fig.subplots_adjust(left=0.01, right=0.99, bottom=0.01, top=0.94, wspace=0.02, hspace=0.12)
    try:
        write_atomically(out, lambda tmp: fig.savefig(tmp, format="png"))
    finally:
        plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, metavar="FOLDER",
                        help="folder with cage.obj, cage_deformed.obj, clothing.obj (the "
                             "garment asset); default: the built-in demo limb")
    parser.add_argument("--small", action="store_true",
                        help="a coarse demo limb (a quick run, for tests)")
    parser.add_argument("-o", "--out", type=Path, default=None,
                        help=f"PNG to write (default: {DEFAULT_OUT}; with --small or --data, "
                             f"compare.png in the working folder, so the README picture is "
                             f"only replaced on purpose)")
    args = parser.parse_args(argv)
    if args.out is None:
        args.out = DEFAULT_OUT if not (args.small or args.data) else Path("compare.png")
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        print("compare.py needs matplotlib: pip install 'usd_somigliana[examples]' "
              "(nothing written)")
        return 0
    try:
        scene = load_scene(args.data, small=args.small)
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    panels, bind_seconds, deform_seconds = deformations(scene)
    render(scene, panels, args.out)
    print(f"{scene.name}: bound {len(scene.points):,} points three ways in {bind_seconds:.2f} s, "
          f"deformed {len(panels) - 1} panels in {deform_seconds:.2f} s; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
