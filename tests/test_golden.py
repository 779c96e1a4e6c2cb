"""Golden outputs: a dense demo bind and bake, and a compressed bind, stay what they were.

The baseline (``baselines/golden.json`` and ``baselines/golden_points.npz``) holds the
SHA-256 of every stored coordinate array (dense, or the compressed blocks' factors and
tables) and of every baked points sample, and the baked points themselves. On the platform
that wrote it (machine, numpy, the BLAS and the CPU kernel it picked) the hashes must match
bit for bit: a restructuring of the code must not change a number. Elsewhere, where BLAS sums
in another order, the baked points must agree within what float32 evaluation allows.

Regenerate (only when a change of the numbers is intended, and say why in the commit):
``python tests/test_golden.py --write``.
"""

from __future__ import annotations

import hashlib
import json
import platform
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

BASELINES = Path(__file__).parent / "baselines"
GOLDEN = BASELINES / "golden.json"
POINTS = BASELINES / "golden_points.npz"
FRAMES = "1:48x16"

sys.path.insert(0, str(Path(__file__).parent))
import tolerances as tol


def _platform() -> str:
    """What decides float32 rounding besides the code: machine, CPU, numpy, BLAS and its kernel."""
    import os

    cpu = "unknown-cpu"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        cpu = platform.processor() or cpu
    try:
        config = np.show_config(mode="dicts")
        blas = config["Build Dependencies"]["blas"]
        blas = f"{blas.get('name')}-{blas.get('version')}"
    except (TypeError, KeyError, AttributeError):  # numpy builds without the dicts mode
        blas = "unknown-blas"
    kernel = os.environ.get("OPENBLAS_CORETYPE", "auto")
    return f"{platform.machine()} {cpu} numpy-{np.__version__} {blas} coretype-{kernel}"


def _digest(value) -> str:
    array = np.ascontiguousarray(np.asarray(value))
    return hashlib.sha256(array.dtype.str.encode() + array.tobytes()).hexdigest()


def _outputs(folder: Path) -> tuple[dict, dict]:
    """(hashes, baked points) of the golden runs, made in ``folder``."""
    from pxr import Usd, UsdGeom

    from usd_somigliana import demo
    from usd_somigliana.usd import bind_file, deform_file

    scene = demo.write_demo_scene(folder / "scene.usda", frames=48)
    small = demo.write_demo_scene(folder / "small.usda", n_around=12, n_rows=8, n_rings=4,
                                  frames=48)
    runs = {
        "dense": (small, {"tolerance": None, "bulge": 0.5}),
        "compressed": (scene, {"tolerance": 1e-5, "min_ratio": 1.2}),
    }
    hashes, points = {}, {}
    for name, (source, options) in runs.items():
        bind_path, out_path = folder / f"{name}.bind.usdc", folder / f"{name}.deformed.usdc"
        bind_file(source, bind_path, demo.CAGE_PATH, [demo.LIMB_PATH], **options)
        deform_file(bind_path, out_path, FRAMES)
        stage = Usd.Stage.Open(str(bind_path))
        prim = stage.GetPrimAtPath(demo.LIMB_PATH)
        for attr in sorted(prim.GetAttributes(), key=lambda a: a.GetName()):
            if attr.GetName().startswith("somigliana:") and attr.HasAuthoredValue():
                value = attr.Get()
                if hasattr(value, "__len__") and not isinstance(value, str):
                    hashes[f"{name} {attr.GetName()}"] = _digest(value)
        baked = Usd.Stage.Open(str(out_path))
        attr = UsdGeom.Mesh(baked.GetPrimAtPath(demo.LIMB_PATH)).GetPointsAttr()
        for t in attr.GetTimeSamples():
            p = np.asarray(attr.Get(t), dtype=np.float32)
            hashes[f"{name} points {t:g}"] = _digest(p)
            points[f"{name}_{t:g}"] = p
        del stage, baked
    return hashes, points


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    return _outputs(tmp_path_factory.mktemp("golden"))


def test_outputs_are_bit_identical_to_the_baseline_on_its_platform(outputs):
    baseline = json.loads(GOLDEN.read_text())
    hashes, _ = outputs
    assert sorted(hashes) == sorted(baseline["hashes"])
    if baseline["platform"] != _platform():
        pytest.skip(f"the baseline was written on {baseline['platform']}; this is "
                    f"{_platform()} (the points are compared within float32 evaluation)")
    changed = [k for k in hashes if hashes[k] != baseline["hashes"][k]]
    assert not changed, f"{len(changed)} outputs changed, first: {changed[0]}"


def test_baked_points_agree_with_the_baseline_on_any_platform(outputs):
    _, points = outputs
    with np.load(POINTS) as stored:
        assert sorted(stored.files) == sorted(points)
        for key in points:
            scale = max(1.0, float(np.abs(stored[key]).max()))
            assert_allclose(points[key], stored[key], rtol=0,
                            atol=tol.CHUNK_ROUNDING * scale, err_msg=key)


if __name__ == "__main__" and "--write" in sys.argv:
    with tempfile.TemporaryDirectory() as tmp:
        found, baked = _outputs(Path(tmp))
    GOLDEN.write_text(json.dumps({"platform": _platform(), "frames": FRAMES,
                                  "hashes": found}, indent=1, sort_keys=True) + "\n")
    np.savez_compressed(POINTS, **baked)
    print(f"wrote {GOLDEN} ({len(found)} hashes) and {POINTS} on {_platform()}")
