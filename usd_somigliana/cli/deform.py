"""``usdsomigliana deform``: bake the deformed points of a frame range, in one process or in
frame chunks on a farm (``--chunk``, ``--plan``)."""

from __future__ import annotations

import json
import os
import sys
import time

from ..farm import chunk_folder, deform_chunked, plan_chunks
from ..parameters import OVERRIDABLE
from ..util.text import plural
from .common import existing_file, log_lines, masked_prims, progress, say
from .options import PROG, add_cluster, add_parameters, frames, parameters, positive_int, prim_paths


def add_parser(sub, common) -> None:
    """The ``deform`` subcommand's options."""
    p = sub.add_parser(
        "deform", parents=[common], help="bake deformed points for a frame range",
        description="Evaluate the bindings of INPUT at every frame and write the points, "
                    "extent, recomputed normals and velocities as time samples into OUTPUT, "
                    "a layer that sublayers INPUT.")
    p.add_argument("input", metavar="INPUT", help="a scene with bound prims")
    p.add_argument("--frames", required=True, type=frames, metavar="FRAMESPEC",
                   help="frames to write, e.g. 1001:1100, 1001:1100x2 or 1,5,10")
    p.add_argument("--mask", type=prim_paths, metavar="PRIM[,PRIM...]",
                   help="deform only the bound prims at or under these paths")
    p.add_argument("--saveEvery", type=positive_int("--saveEvery"), default=50, metavar="N",
                   help="save the output every N frames to bound memory (default: 50)")
    p.add_argument("--stretchPrimvars", action="store_true", default=None,
                   help="also bake primvars:somigliana:stretch and principalStretch (area and "
                        "principal stretch per point, for look development); default: as "
                        "each binding's somigliana:stretchPrimvars says")
    p.add_argument("--within", type=frames, metavar="FRAMESPEC",
                   help="the whole range these frames are a chunk of: the velocities at the "
                        "first and last frame use its neighbouring frames, so that chunks "
                        "baked apart stitch into one bake (default: --frames)")
    add_parameters(p, "override the stored ones; Somigliana bindings only", stored=True)
    farm = p.add_argument_group("farm runs")
    farm.add_argument("--chunk", type=positive_int("--chunk"), metavar="N",
                      help="cut the frames into chunks of N, bake each into its own layer in "
                           "OUTPUT_STEM.chunks/ on a Dask cluster (without --workers or "
                           "--scheduler: a local one, one worker per core) and make OUTPUT a "
                           "layer that stitches them as value clips; a rerun keeps the "
                           "chunks that are complete and up to date")
    add_cluster(farm, "with --chunk: bake the chunks",
                 "(default: one per core)", group=True)
    farm.add_argument("--plan", action="store_true",
                      help="with --chunk: print the chunk and stitch commands as JSON for a "
                           "farm manager and run nothing (the chunk folder is created, so "
                           "that the commands run as printed)")
    p.add_argument("-o", "--out", required=True, metavar="OUTPUT",
                   help="the layer of deformed points to write")
    p.set_defaults(func=run, usage_error=p.error)


def run(args) -> int:
    from ..usd import deform_file

    existing_file(args.input)
    if args.chunk is None:
        for given, option in ((args.workers, "--workers"), (args.scheduler, "--scheduler"),
                              (args.plan or None, "--plan")):
            if given is not None:
                args.usage_error(f"{option} needs --chunk N (a farm run cuts the frames into "
                                 f"chunks)")
    elif args.within is not None:
        args.usage_error("--within is for a single chunk; with --chunk the run computes "
                         "each chunk's range itself")
    if args.plan and (args.workers is not None or args.scheduler is not None):
        args.usage_error("--plan runs nothing, so it takes no --workers or --scheduler")
    start = time.perf_counter()
    prims = masked_prims(args.input, args.mask) if args.mask else None
    if args.chunk is not None:
        return _deform_chunked(args, prims, start)
    report = deform_file(args.input, args.out, args.frames, prims=prims,
                         save_every=args.saveEvery, progress=progress(),
                         stretch_primvars=args.stretchPrimvars, within=args.within,
                         **parameters(args))
    say(args, f"deformed {_describe_report(report)} in {time.perf_counter() - start:.2f} s; "
               f"wrote {args.out}")
    for line in report.lines():
        print(f"note: {line}", file=sys.stderr)
    return 0


def _deform_chunked(args, prims, start: float) -> int:

    if args.plan:
        return _print_plan(args, plan_chunks(args.out, args.frames, args.chunk), prims)

    report = deform_chunked(args.input, args.out, args.frames, args.chunk,
                            workers=args.workers, scheduler=args.scheduler, prims=prims,
                            save_every=args.saveEvery, stretch_primvars=args.stretchPrimvars,
                            progress=progress(), log=log_lines(), **parameters(args))
    counts = ", ".join(f"{report.count(s)} {s}" for s in ("baked", "reused", "retried")
                       if report.count(s))
    for line in report.notes:
        print(f"note: {line}", file=sys.stderr)
    print(f"{plural(len(report.chunks), 'chunk')} ({counts}) in {chunk_folder(args.out)}; "
          f"stitched into {args.out} in {time.perf_counter() - start:.2f} s", file=sys.stderr)
    return 0


def _print_plan(args, chunks, prims) -> int:
    """The farm plan as JSON on stdout: each chunk's command, then the stitch command. The
    chunk folder is created, so that the commands run as printed."""
    from ..usd import plan_deform
    from ..usd.files import check_paths, open_input

    source, output = check_paths(args.input, args.out)
    stage = open_input(source, [(output, "output")],
                       [(chunk_folder(output), "the chunk folder")])
    plan_deform(stage, args.frames, prims=prims, stretch_primvars=args.stretchPrimvars,
                **parameters(args))  # refuse what the chunks would refuse, before printing
    options = []
    if args.mask:
        options += ["--mask", ",".join(args.mask)]
    options += ["--saveEvery", str(args.saveEvery)]
    if args.stretchPrimvars:
        options += ["--stretchPrimvars"]
    for entry in OVERRIDABLE:
        value = getattr(args, entry.name)
        if value is not None:
            options += [entry.flag, repr(float(value))]
    folder = chunk_folder(output)
    os.makedirs(folder, exist_ok=True)
    plan = {
        "chunks": [{"frames": c.spec,
                    "command": [PROG, "deform", source, "--frames", c.spec, "--within",
                                args.frames, *options, "-o", c.path]} for c in chunks],
        "stitch": {"command": [PROG, "stitch", *(c.path for c in chunks), "--manifest",
                               os.path.join(folder, "manifest.usda"), "-o", output]},
    }
    print(json.dumps(plan, indent=2))
    return 0


def _describe_report(report) -> str:
    return (f"{plural(len(report.prims), 'prim')} ({plural(report.n_points, 'point')}) on "
            f"{plural(len(report.cages), 'cage')} over {plural(len(report.frames), 'frame')}")
