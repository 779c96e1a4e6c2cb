"""Plain helpers the test modules share (fixtures live in conftest.py): the command-line
runner, its environment, the one-line error check and a damaged-binding override layer."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

from pxr import Sdf, Usd

__all__ = ["IMPORT_ROOT", "cli_env", "one_error_line", "override_layer", "run_cli"]

#: The folder that holds the usd_somigliana package under test.
IMPORT_ROOT = str(Path(__file__).resolve().parents[1])


def cli_env() -> dict:
    """The environment of a subprocess that runs the package under test: it on PYTHONPATH,
    this interpreter's folder on PATH (for the ``usdsomigliana`` entry point), and no
    PXR_PLUGINPATH_NAME (the package registers its schema itself)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [IMPORT_ROOT] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
    env["PATH"] = os.path.dirname(sys.executable) + os.pathsep + env.get("PATH", "")
    env.pop("PXR_PLUGINPATH_NAME", None)
    return env


def run_cli(*args, cwd=None, timeout=600):
    """Run ``usdsomigliana ARGS`` in a fresh interpreter (stderr is not a terminal)."""
    return subprocess.run([sys.executable, "-m", "usd_somigliana.cli", *map(str, args)],
                          cwd=cwd, env=cli_env(), capture_output=True, text=True,
                          timeout=timeout, check=False)


def one_error_line(result, *patterns):
    """stderr is exactly one line 'error: ...' matching every pattern."""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: "), result.stderr
    for pattern in patterns:
        assert re.search(pattern, lines[0]), lines[0]


def override_layer(base: Path, out: Path, edit) -> Path:
    """A layer over ``base`` with one edit made on its stage (to damage a binding)."""
    layer = Sdf.Layer.CreateNew(str(out))
    layer.subLayerPaths.append(str(base))
    stage = Usd.Stage.Open(layer)
    edit(stage)
    layer.Save()
    return out
