"""``usdsomigliana check``: run the validators on a file, or check one cage before a bind."""

from __future__ import annotations

from ..util.text import plural
from .common import open_stage
from .options import prim_path, time_code


def add_parser(sub, common) -> None:
    """The ``check`` subcommand's options."""
    p = sub.add_parser(
        "check", parents=[common], help="validate the bindings of a file",
        description="Run the usdSomigliana validators (and USD's composition check) on "
                    "FILE, as usdchecker does: exit 1 on errors, and with --strict on "
                    "warnings too.")
    p.add_argument("file", metavar="FILE")
    p.add_argument("--strict", action="store_true", help="warnings fail the check too")
    p.add_argument("--allValidators", action="store_true",
                   help="also run every other validator registered with USD")
    p.add_argument("--cage", type=prim_path, metavar="PRIM",
                   help="check only this Mesh as a cage, bound or not (before a bind): "
                        "closed, manifold, no bowtie vertices, outward, faces thick enough "
                        "for float32, no self-intersections")
    p.add_argument("--time", type=time_code, metavar="T",
                   help="with --cage: the time code to read it at (default: the default "
                        "time, or its first sample when it is only time sampled)")
    p.set_defaults(func=run, usage_error=p.error)


def run(args) -> int:
    from pxr import UsdValidation

    from ..usd.validation import validate

    stage = open_stage(args.file, resolved=False)
    if args.cage is not None:
        return _check_cage(args, stage)
    if args.time is not None:
        args.usage_error("--time is for --cage PRIM (the validators read every time)")
    registry = UsdValidation.ValidationRegistry()
    extra = []
    if args.allValidators:
        extra = list(registry.GetOrLoadAllValidators())
    elif registry.HasValidator("usdValidation:CompositionErrorTest"):
        extra = [registry.GetOrLoadValidatorByName("usdValidation:CompositionErrorTest")]
    errors = validate(stage, extra_validators=extra)
    kinds = UsdValidation.ValidationErrorType
    n_errors = sum(e.GetType() == kinds.Error for e in errors)
    n_warnings = sum(e.GetType() == kinds.Warn for e in errors)
    for e in errors:
        label = {kinds.Error: "Error", kinds.Warn: "Warning"}.get(e.GetType(), "Info")
        print(f"{label}: ({e.GetIdentifier()}) {e.GetMessage()}")
    failed = n_errors > 0 or (args.strict and n_warnings > 0)
    summary = f"{plural(n_errors, 'error')}, {plural(n_warnings, 'warning')}"
    print(f"{'Failed' if failed else 'Success'}! {args.file}: {summary}")
    return 1 if failed else 0


def _check_cage(args, stage) -> int:
    """``check FILE --cage PRIM``: the cage's own checks, in check's words and exit codes."""
    from ..usd import check_cage

    if args.allValidators:
        args.usage_error("--cage checks one cage; --allValidators is for the whole file")
    problems = check_cage(stage, args.cage, time=args.time)
    n_errors = sum(p.severity == "error" for p in problems)
    n_warnings = len(problems) - n_errors
    for p in problems:
        label = "Error" if p.severity == "error" else "Warning"
        print(f"{label}: (usdSomigliana:cage:{p.kind}) {p.message}")
    failed = n_errors > 0 or (args.strict and n_warnings > 0)
    summary = f"{plural(n_errors, 'error')}, {plural(n_warnings, 'warning')}"
    print(f"{'Failed' if failed else 'Success'}! {args.file} cage {args.cage}: {summary}")
    return 1 if failed else 0
