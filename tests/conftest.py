"""Shared test fixtures: the command-line runner, a small demo scene and the shared real
assets with their skip (plain helpers are in helpers.py, shared scenes in scenes.py and
cages.py)."""

import sys
from pathlib import Path

import pytest

# Make the helper modules (cages, helpers, scenes, tolerances) importable whatever the
# invocation directory.
sys.path.insert(0, str(Path(__file__).parent))

from cages import HUGGING, hugging_asset, shared_garment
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


@pytest.fixture(scope="session")
def garment():
    """The shared garment asset: (cage points, triangles, posed cage points, mesh points,
    mesh faces); the test skips where ../shared/data/clothing is absent."""
    return shared_garment()


@pytest.fixture(scope="session", params=HUGGING)
def hugging(request):
    """Each real mesh of ../shared/data/hugging in its hand-made cage: (name, cage points,
    cage triangles, mesh points); the test skips where the folder is absent."""
    return hugging_asset(request.param)
