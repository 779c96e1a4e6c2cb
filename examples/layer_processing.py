"""Open a shot, bind and deform it with the Python API, writing override layers.

The shot is never edited. Three layers are written next to each other in OUTDIR:

- ``bind.usdc``: ``over`` prims holding the binding (SomiglianaBindingAPI and its data), from
  :func:`usd_somigliana.usd.bind`;
- ``deformed.usdc``: ``over`` prims holding ``points`` (and ``extent``) time samples, from
  :func:`usd_somigliana.usd.deform_stage`;
- ``shot_deformed.usda``: what a renderer or usdview opens, sublayering
  ``deformed.usdc``, ``bind.usdc`` and the shot, strongest first.

    python examples/layer_processing.py                          # the built-in demo scene
    python examples/layer_processing.py --data ../shared/data/clothing
    python examples/layer_processing.py shot.usda --cage /World/Cage --meshes /World/Body \\
        --frames 1001:1100 --out OUTDIR [--tolerance 1e-5]

``--tolerance`` stores the coordinates compressed (formatVersion 2) where that saves 2x,
as ``usdsomigliana bind`` does by default; without it the binding is dense and exact.

The same work in two commands: ``usdsomigliana bind`` then ``usdsomigliana deform``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from pxr import Sdf, Usd, UsdUtils

import usd_somigliana.usd as su  # registers the schema: import before opening any stage

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _scenes import write_garment_shot


def process_shot(shot: Path, outdir: Path, cage: str, meshes: list[str], frames=None,
                 tolerance: float | None = None, **parameters) -> dict:
    """Bind ``meshes`` to ``cage`` in ``shot`` and bake ``frames``; return the paths written.

    ``frames`` is a frame spec ("1:48", "1001:1100x2") or None for the shot's time range;
    ``tolerance`` compresses the binding (None: dense); ``parameters`` are poisson_ratio,
    bulge, blend for the binding.
    """
    outdir.mkdir(parents=True, exist_ok=True)
    shot_layer = Sdf.Layer.FindOrOpen(str(shot))
    if shot_layer is None:
        raise OSError(f"cannot open {shot}")
    stage = Usd.Stage.Open(shot_layer)

    # 1. Bind into a layer of its own; the shot's stage does not see it yet.
    start = time.perf_counter()
    bind_layer = Sdf.Layer.CreateAnonymous("bind.usdc")
    bound = su.bind(stage, cage, meshes, layer=bind_layer, progress=True,
                    tolerance=tolerance, **parameters)
    print(f"bound {len(bound)} prim(s) to {cage} in {time.perf_counter() - start:.2f} s")
    for line in bound.storage.values():     # with a tolerance: how each prim is stored
        print(line)

    # 2. Compose binding over shot in memory and bake the frames into a third layer.
    assembly = Sdf.Layer.CreateAnonymous("shot_deformed.usda")
    UsdUtils.CopyLayerMetadata(shot_layer, assembly, skipSublayers=True)
    assembly.subLayerPaths[:] = [bind_layer.identifier, shot_layer.identifier]
    composed = Usd.Stage.Open(assembly)
    if frames is None:
        frames = f"{composed.GetStartTimeCode():g}:{composed.GetEndTimeCode():g}"
    deform_layer = Sdf.Layer.CreateAnonymous("deformed.usdc")
    start = time.perf_counter()
    report = su.deform_stage(composed, su.parse_frames(frames), deform_layer, progress=True)
    print(f"deformed {report.n_points:,} points over frames {frames} "
          f"({len(report.frames)} frames) in {time.perf_counter() - start:.2f} s")
    for line in report.lines():
        print(f"note: {line}")

    # 3. Write the layers, then the assembly with paths relative to it.
    paths = {"bind": outdir / "bind.usdc", "deformed": outdir / "deformed.usdc",
             "shot": outdir / "shot_deformed.usda"}
    for layer, key in ((bind_layer, "bind"), (deform_layer, "deformed")):
        layer.comment = f"usd_somigliana examples/layer_processing.py over {shot.name}"
        if not layer.Export(str(paths[key])):
            raise OSError(f"cannot write {paths[key]}")
    # A new layer: editing the sublayers of `assembly` would recompose `composed` on paths
    # that only resolve once the layer is in OUTDIR.
    final = Sdf.Layer.CreateAnonymous("shot_deformed.usda")
    UsdUtils.CopyLayerMetadata(shot_layer, final, skipSublayers=True)
    final.comment = "usd_somigliana examples/layer_processing.py: deformed over bind over shot"
    final.subLayerPaths[:] = ["./deformed.usdc", "./bind.usdc",
                              Path(os.path.relpath(shot.resolve(), outdir.resolve())).as_posix()]
    if not final.Export(str(paths["shot"])):
        raise OSError(f"cannot write {paths['shot']}")
    return paths


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("shot", nargs="?", type=Path,
                        help="the shot (default: the demo scene, or --data's garment)")
    parser.add_argument("--cage", help="cage prim (required with a shot)")
    parser.add_argument("--meshes", help="PRIM[,PRIM...] to bind (required with a shot)")
    parser.add_argument("--frames", help="frame spec (default: the shot's time range)")
    parser.add_argument("--data", type=Path, metavar="FOLDER",
                        help="build the shot from the garment asset in FOLDER")
    parser.add_argument("--out", type=Path, default=Path("layer_processing_out"),
                        help="folder to write (default: ./layer_processing_out)")
    parser.add_argument("--tolerance", type=float, default=None,
                        help="compress the binding within this fraction of the cage's "
                             "extent (default: dense, exact)")
    args = parser.parse_args(argv)
    if args.shot is not None and not (args.cage and args.meshes):
        parser.error("a shot needs --cage and --meshes")
    args.out.mkdir(parents=True, exist_ok=True)
    if args.shot is not None:
        shot, cage, meshes = args.shot, args.cage, args.meshes.split(",")
    elif args.data is not None:
        shot = write_garment_shot(args.data, args.out / "garment_shot.usda")
        cage, meshes = "/World/Cage", ["/World/Garment"]
    else:
        from usd_somigliana import demo

        shot = demo.write_demo_scene(args.out / "scene.usda")
        cage, meshes = demo.CAGE_PATH, [demo.LIMB_PATH]
    try:
        paths = process_shot(shot, args.out, cage, meshes, args.frames,
                             tolerance=args.tolerance)
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
