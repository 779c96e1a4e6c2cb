"""``usdsomigliana``: bind, deform, inspect and check cage bindings in USD files.

Each subcommand is a thin wrapper over one library call (:mod:`usd_somigliana.usd`), in the
manner of OpenUSD's own tools (usdchecker, usdrecord): positional inputs, ``-o/--out``, frame
specs such as ``1001:1100x2``, ``--mask PRIM[,PRIM...]``, ``--strict``.

Exit codes: 0 success, 1 a data error (a missing or unreadable file, a prim that is not
there or not usable, a failed check, an output another process is writing; one line
``error: ...`` on stderr), 2 a usage error (argparse), 130 on SIGINT, 143 on SIGTERM and 129
on SIGHUP (no temporary file is left behind). Outputs are written to a temporary file and
moved into place, so a failure never leaves a partial file behind. Progress bars appear on
long work only when stderr is a terminal.

The package keeps one small module per subcommand (``bind``, ``deform``, ``stitch``,
``info``, ``check``, ``demo``: its options and its body) over the shared ``options`` (argument
types and option groups) and ``common`` (what the bodies share); ``main`` builds the parser
and maps errors to exit codes.
"""

from .main import build_parser, main

__all__ = ["build_parser", "main"]
