"""Shared test fixtures: the command-line runner and a small demo scene (plain helpers are
in helpers.py, shared scenes in scenes.py and cages.py)."""

import sys
from pathlib import Path

import pytest

# Make the helper modules (cages, helpers, scenes, tolerances) importable whatever the
# invocation directory.
sys.path.insert(0, str(Path(__file__).parent))

from helpers import run_cli


@pytest.fixture(name="run_cli")
def run_cli_fixture():
    """:func:`helpers.run_cli` as a fixture."""
    return run_cli


@pytest.fixture(scope="module")
def small_demo_scene(tmp_path_factory) -> Path:
    """A small demo scene (86-point limb in a 24-point cage, 6 frames) in its own folder."""
    from usd_somigliana import demo

    path = tmp_path_factory.mktemp("scene") / "scene.usda"
    return demo.write_demo_scene(path, n_around=12, n_rows=8, n_rings=4, frames=6)
