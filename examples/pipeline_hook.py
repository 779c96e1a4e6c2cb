"""A pipeline hook: after a cage animation is published, re-deform what depends on it.

A publish callback, a farm job or a file watcher calls :func:`on_cage_publish` with a
binding layer (written by ``usdsomigliana bind`` or :func:`usd_somigliana.usd.bind_file`,
which sublayers the shot, which in turn sublayers the published cage animation) and the
deformed layer to keep up to date. The hook

1. checks every binding (:func:`usd_somigliana.usd.binding_status`); if one is stale (the
   cage's topology or point count changed), it rebinds every prim of the binding layer from
   the shot at the original bind time with the same coordinates, and carries every authored
   evaluation parameter (time samples included) over to the new layer (a warning in the log);
2. fingerprints what the deformation reads (the binding layer's bytes; the cages' topology and
   world-space points at every frame; the bound prims' world transforms, points and weight
   primvars at every frame) and compares it with the fingerprint stored next to the deformed
   layer; if nothing changed it skips the work;
3. otherwise re-deforms (:func:`usd_somigliana.usd.deform_file`, which replaces the output
   atomically) and stores the new fingerprint.

Everything is logged through the ``logging`` module (logger ``usd_somigliana.pipeline_hook``).

    python examples/pipeline_hook.py [--out FOLDER]

runs a walk-through on the demo limb: first publish, an unchanged re-publish (skipped), a new
animation (re-deformed) and a re-triangulated cage (rebound, then re-deformed).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt

import usd_somigliana.usd as su  # registers the schema: import before opening any stage
from usd_somigliana.util.atomic import write_atomically

log = logging.getLogger("usd_somigliana.pipeline_hook")


@dataclass
class HookResult:
    """What :func:`on_cage_publish` did: ``action`` is "skipped", "deformed" or "rebound"
    (rebound and deformed)."""

    action: str
    fingerprint: str
    report: object = None


def _state_path(deformed: Path) -> Path:
    return deformed.with_name(deformed.name + ".somigliana.json")


def _write_atomically(path: Path, text: str) -> None:
    write_atomically(path, lambda tmp: Path(tmp).write_text(text))


def fingerprint(stage: Usd.Stage, bind_path: Path, frames) -> str:
    """SHA-256 of what a deformation of ``stage`` over ``frames`` reads: the binding layer's
    bytes; for every cage its topology and world-space points at every frame; for every bound
    prim its world transform, points and weight primvar at every frame."""
    digest = hashlib.sha256(Path(bind_path).read_bytes())
    prims = su.bound_prims(stage)
    cages = sorted({str(t) for p in prims
                    for t in p.GetRelationship("somigliana:cage").GetTargets()})
    digest.update(json.dumps([cages, list(map(float, frames))]).encode())

    def add(values, dtype="<f4"):
        digest.update(np.ascontiguousarray(values if values is not None else [],
                                           dtype=dtype).tobytes())

    for path in cages:
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath(path))
        for attr in (mesh.GetFaceVertexCountsAttr(), mesh.GetFaceVertexIndicesAttr()):
            add(attr.Get(), dtype="<i4")
        for t in frames:
            add(su.world_points(mesh.GetPrim(), t))
    for prim in prims:
        weights = prim.GetAttribute("somigliana:weightPrimvar").Get() or ""
        primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar(weights) if weights else None
        points = UsdGeom.PointBased(prim).GetPointsAttr()
        for t in frames:
            add(su.world_transform(prim, t), dtype="<f8")
            add(points.Get(t))
            if primvar:
                add(primvar.Get(t))
    return digest.hexdigest()


def _rebind(bind_path: Path, prims) -> None:
    """Rebind every prim of the binding layer from its shot (its only sublayer) as it was
    bound, and carry the authored evaluation parameters over to the new layer."""
    layer = Sdf.Layer.FindOrOpen(str(bind_path))
    if len(layer.subLayerPaths) != 1:
        raise ValueError(f"{bind_path} has {len(layer.subLayerPaths)} sublayers; the hook "
                         f"rebinds from a binding layer over exactly one shot")
    shot = layer.ComputeAbsolutePath(layer.subLayerPaths[0])
    old = Sdf.Layer.CreateAnonymous(".usda")     # what the new layer must keep authored
    old.TransferContent(layer)
    groups = {}
    for prim in prims:
        key = tuple(str(t) for t in prim.GetRelationship("somigliana:cage").GetTargets())
        kind = prim.GetAttribute("somigliana:coordinates").Get()
        bind_time = prim.GetAttribute("somigliana:bindTime").Get()
        if bind_time is None or math.isnan(bind_time):     # NaN: the default time
            bind_time = None                               # (and NaN != NaN as a key)
        groups.setdefault((key, kind, bind_time), []).append(prim.GetPath())
    if len(groups) != 1:
        raise ValueError(f"{bind_path} holds bindings to several cages, kinds or bind times; "
                         f"rebind them with usdsomigliana bind")
    ((cage,), kind, time), meshes = next(iter(groups.items()))
    log.warning("rebinding %s to %s (%s, bind time %s) from %s",
                ", ".join(map(str, meshes)), cage, kind,
                "default" if time is None else f"{time:g}", shot)
    su.bind_file(shot, bind_path, cage, meshes, time=time, coordinates=kind)
    new = Sdf.Layer.FindOrOpen(str(bind_path))
    for path in meshes:
        for name in su.PARAMETER_FALLBACKS:
            spec_path = path.AppendProperty(name)
            if old.GetAttributeAtPath(spec_path):      # authored before: keep it, samples too
                Sdf.CopySpec(old, spec_path, new, spec_path)
    new.Save()


def on_cage_publish(bind_path, deformed_path, frames, *, force: bool = False) -> HookResult:
    """Bring ``deformed_path`` up to date after a cage publish (see the module docstring).

    Parameters
    ----------
    bind_path : str or os.PathLike
        The binding layer (sublayering the shot that sees the published cage).
    deformed_path : str or os.PathLike
        The deformed layer to keep up to date; its fingerprint lives next to it in
        ``<name>.somigliana.json``.
    frames : list of float
        The frames to bake (:func:`usd_somigliana.usd.parse_frames` of a frame spec).
    force : bool
        Re-deform even if nothing changed.

    Returns
    -------
    HookResult

    Raises
    ------
    ValueError, OSError
        From the library (a binding that cannot be rebound, an unreadable layer).
    """
    bind_path, deformed_path = Path(bind_path), Path(deformed_path)
    stage = Usd.Stage.Open(str(bind_path))
    # A long-running host keeps opened layers in memory: read the publish from disk.
    stage.Reload()
    prims = su.bound_prims(stage)
    if not prims:
        raise ValueError(f"{bind_path} has no bound prims")
    action = "deformed"
    stale = {str(p.GetPath()): su.binding_status(p) for p in prims}
    stale = {path: problems for path, problems in stale.items() if problems}
    if stale:
        for path, problems in stale.items():
            log.warning("%s: %s", path, "; ".join(problems))
        _rebind(bind_path, prims)
        stage = Usd.Stage.Open(str(bind_path))
        action = "rebound"

    new = fingerprint(stage, bind_path, frames)
    state = _state_path(deformed_path)
    old = json.loads(state.read_text()).get("fingerprint") if state.is_file() else None
    if not force and old == new and deformed_path.is_file():
        log.info("%s is up to date (cage unchanged); skipping", deformed_path)
        return HookResult("skipped", new)

    log.info("deforming %s over %d frames into %s", bind_path, len(frames), deformed_path)
    report = su.deform_file(bind_path, deformed_path, frames)
    _write_atomically(state, json.dumps({"fingerprint": new, "frames": list(frames)}))
    log.info("wrote %s: %d points of %d prim(s) at %d frames", deformed_path, report.n_points,
             len(report.prims), len(report.frames))
    for line in report.lines():
        log.warning("%s", line)
    return HookResult(action, new, report)


# --- the walk-through ----------------------------------------------------------------------

def publish_cage_animation(path: Path, *, bend: float, twist: float, frames: int = 24,
                           flip_diagonals: bool = False) -> None:
    """Publish (atomically) a layer that overrides the demo cage's points, and with
    ``flip_diagonals`` its triangles (the other diagonal of every side quad)."""
    from usd_somigliana import demo

    rest, faces = demo.limb_cage()
    times, poses = demo.demo_animation(rest, frames, bend=math.radians(bend),
                                       twist=math.radians(twist))
    if flip_diagonals:
        # limb_cage lists, ring by ring, the six (a, b, c) then the six (a, c, d) of the side
        # quads a-b-c-d, and 8 cap triangles last; use the other diagonal b-d instead.
        quads = faces[:-8].reshape(-1, 2, 6, 3)
        a, b, c = np.moveaxis(quads[:, 0], -1, 0)
        d = quads[:, 1, :, 2]
        flipped = np.stack([np.stack([a, b, d], -1), np.stack([b, c, d], -1)], axis=1)
        faces = np.vstack([flipped.reshape(-1, 3), faces[-8:]])
    layer = Sdf.Layer.CreateAnonymous(path.name)
    stage = Usd.Stage.Open(layer)
    cage = stage.OverridePrim(demo.CAGE_PATH)
    points = cage.CreateAttribute("points", Sdf.ValueTypeNames.Point3fArray)
    for t, pose in zip(times, poses):
        points.Set(Vt.Vec3fArray.FromNumpy(pose.astype(np.float32)), float(t))
    if flip_diagonals:
        cage.CreateAttribute("faceVertexIndices", Sdf.ValueTypeNames.IntArray).Set(
            Vt.IntArray.FromNumpy(faces.astype(np.int32).ravel()))
    write_atomically(path, layer.Export)
    log.info("published %s (bend %g, twist %g%s)", path.name, bend, twist,
             ", re-triangulated" if flip_diagonals else "")


def walkthrough(outdir: Path, frames: int = 24) -> list[str]:
    """Run the four publishes of the module docstring in ``outdir``; return the actions."""
    from usd_somigliana import demo

    outdir.mkdir(parents=True, exist_ok=True)
    demo.write_demo_scene(outdir / "asset.usda", frames=frames)
    publish_cage_animation(outdir / "cage_anim.usda", bend=60, twist=30, frames=frames)
    shot = Sdf.Layer.CreateNew(str(outdir / "shot.usda"))
    shot.subLayerPaths[:] = ["./cage_anim.usda", "./asset.usda"]
    shot.startTimeCode, shot.endTimeCode = 1, frames
    shot.Save()
    su.bind_file(outdir / "shot.usda", outdir / "bind.usdc", demo.CAGE_PATH, [demo.LIMB_PATH],
                 bulge=0.5)
    log.info("bound %s in %s", demo.LIMB_PATH, outdir / "bind.usdc")

    spec = su.parse_frames(f"1:{frames}")
    bind, deformed = outdir / "bind.usdc", outdir / "deformed.usdc"
    actions = [on_cage_publish(bind, deformed, spec).action]
    publish_cage_animation(outdir / "cage_anim.usda", bend=60, twist=30, frames=frames)
    actions.append(on_cage_publish(bind, deformed, spec).action)
    publish_cage_animation(outdir / "cage_anim.usda", bend=75, twist=-45, frames=frames)
    actions.append(on_cage_publish(bind, deformed, spec).action)
    publish_cage_animation(outdir / "cage_anim.usda", bend=75, twist=-45, frames=frames,
                           flip_diagonals=True)
    actions.append(on_cage_publish(bind, deformed, spec).action)
    return actions


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("pipeline_hook_out"),
                        help="folder for the walk-through (default: ./pipeline_hook_out)")
    parser.add_argument("--frames", type=int, default=24, help="frames per publish")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        actions = walkthrough(args.out, args.frames)
    except (OSError, ValueError) as exc:
        log.error("%s", exc)
        return 1
    print("actions:", ", ".join(actions))
    return 0


if __name__ == "__main__":
    sys.exit(main())
