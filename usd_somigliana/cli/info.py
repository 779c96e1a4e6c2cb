"""``usdsomigliana info``: list the bound prims of a file, as text or JSON."""

from __future__ import annotations

import json

from ..util.text import plural, ratio_text, size_text
from .common import fmt, open_stage
from .options import PROG


def add_parser(sub, common) -> None:
    """The ``info`` subcommand's options."""
    p = sub.add_parser(
        "info", parents=[common], help="list the bound prims of a file",
        description="List the bound prims of FILE: their cage, coordinates, parameters and "
                    "binding sizes (N points, V cage points, F cage triangles, MiB stored).")
    p.add_argument("file", metavar="FILE")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..usd import binding_summary, bound_prims
    from ..usd.schema import binding_names

    stage = open_stage(args.file)
    summaries = [binding_summary(p, name) for p in bound_prims(stage)
                 for name in binding_names(p) or [None]]
    if args.json:
        print(json.dumps({"file": args.file, "boundPrims": summaries}, indent=2))
        return 0
    start, end = stage.GetStartTimeCode(), stage.GetEndTimeCode()
    times = f", time codes {start:g}-{end:g}" if stage.HasAuthoredTimeCodeRange() else ""
    prims = list(dict.fromkeys(s["prim"] for s in summaries))
    several = len(prims) != len(summaries)
    print(f"{args.file}: {plural(len(prims), 'bound prim')}{times}"
          + (f", {plural(len(summaries), 'binding')}" if several else ""))
    bound: dict = {}
    for s in summaries:
        bound.setdefault(s["prim"], s)
    for s in summaries:
        rides = bound.get(s["cage"]) if isinstance(s["cage"], str) else None
        cage = (f"{s['cage']} (itself bound to {rides['cage']}: deform bakes it first)"
                if rides else s["cage"] or "(none)")
        when = "the default time" if s["bindTime"] is None else f"time {s['bindTime']:g}"
        params = " ".join(f"{k}={fmt(v['value'])}" + ("*" if v.get("timeSamples") else "")
                          for k, v in s["parameters"].items())
        status = "ok" if not s["problems"] else (
            f"{plural(len(s['problems']), 'problem')} (first: {s['problems'][0]}); run "
            f"'{PROG} check {args.file}'")
        title = s["prim"] if s.get("name") is None else f"{s['prim']} [binding {s['name']}]"
        print(f"{title}\n"
              f"  cage         {cage}\n"
              f"  coordinates  {s['coordinates']}, bound at {when}\n"
              f"  binding      N={s['N']} points, V={s['V']} cage points, F={s['F']} cage "
              f"triangles, {_describe_storage(s)}\n"
              f"  parameters   {params}\n"
              + (f"  extended     {_describe_extended(s['extended'])}\n"
                 if s.get("extended") else "")
              + f"  status       {status}")
    if any(v.get("timeSamples") for s in summaries for v in s["parameters"].values()):
        print("(* animated: the default value is shown)")
    return 0


def _describe_storage(s: dict) -> str:
    if s.get("storage") != "compressed":
        return f"{size_text(s['bytes'])} dense"
    text = (f"{size_text(s['bytes'])} compressed within {fmt(s['tolerance'])} "
            f"({size_text(s['denseBytes'])} dense, {ratio_text(s['denseBytes'], s['bytes'])})")
    if s.get("layout") != "nested":
        return text
    tree = f"; nested, a tree of depth {s['treeDepth']}"
    if s.get("nearShare") is not None:
        tree += (f", its factors {s['nearShare']:.0%} near (dense leaf blocks), "
                 f"{s['farShare']:.0%} far (interpolations and couplings)")
    return text + tree


def _describe_extended(e: dict) -> str:
    return (f"{e['outside']} outside, {e['onCage']} on the cage, {e['overlap']} in an overlap; "
            f"farthest {e['farthest']:.2g} of the cage size")
