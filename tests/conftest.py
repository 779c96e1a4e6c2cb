"""Shared test fixtures: the command-line runner and a small demo scene."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

# Make tests/cages.py importable as `cages` whatever the invocation directory.
sys.path.insert(0, str(Path(__file__).parent))

IMPORT_ROOT = str(Path(__file__).resolve().parents[1])


def run_cli(*args, cwd=None, timeout=600):
    """Run ``usdsomigliana ARGS`` in a fresh interpreter (stderr is not a terminal)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [IMPORT_ROOT] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
    env.pop("PXR_PLUGINPATH_NAME", None)
    return subprocess.run([sys.executable, "-m", "usd_somigliana.cli", *map(str, args)],
                          cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout,
                          check=False)


@pytest.fixture(name="run_cli")
def run_cli_fixture():
    """:func:`run_cli` as a fixture, so that test modules need not import each other."""
    return run_cli


@pytest.fixture(scope="module")
def small_demo_scene(tmp_path_factory) -> Path:
    """A small demo scene (86-point limb in a 24-point cage, 6 frames) in its own folder."""
    from usd_somigliana import demo

    path = tmp_path_factory.mktemp("scene") / "scene.usda"
    return demo.write_demo_scene(path, n_around=12, n_rows=8, n_rings=4, frames=6)
