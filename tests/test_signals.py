"""Termination signals and concurrent writers, on real `usdsomigliana deform` processes.

A farm scheduler pre-empts with SIGTERM, a closed terminal sends SIGHUP: the run must stop
with 128 + the signal number and leave no temporary file (nor the lock); a second writer of
the same output is refused while the first runs; temporary files that a killed run left are
removed by the next writer of that output.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import usd_somigliana.usd as su
from usd_somigliana import demo

#: A frame spec long enough to still be running when the signal comes (about 47,000 frames of
#: a tiny scene; the runs are stopped long before the end).
LONG_FRAMES = "1:48x0.001"


@pytest.fixture(scope="module")
def bound(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("signals")
    scene = demo.write_demo_scene(folder / "scene.usda", n_around=12, n_rows=8, n_rings=4)
    su.bind_file(scene, folder / "bind.usdc", demo.CAGE_PATH, [demo.LIMB_PATH])
    return folder / "bind.usdc"


def _start(bind: Path, out: Path, frames: str = LONG_FRAMES) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "usd_somigliana.cli", "deform", str(bind), "--frames", frames,
           "--saveEvery", "100000", "-o", str(out)]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_writer(out: Path, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    """Until the writer holds the output's lock (it writes from then on)."""
    lock = out.with_name(f".{out.name}.lock")
    deadline = time.monotonic() + timeout
    while not lock.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the writer never started"
        time.sleep(0.05)
    time.sleep(0.5)                       # well inside the frame loop


def _leftovers(folder: Path, out: Path) -> list:
    return sorted(p.name for p in folder.iterdir()
                  if p.name.startswith(f".{out.stem}") or p.name == out.name)


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_a_termination_signal_stops_the_run_and_leaves_nothing(tmp_path, bound, signum):
    out = tmp_path / "deformed.usdc"
    proc = _start(bound, out)
    _wait_for_writer(out, proc)
    proc.send_signal(signum)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signum, stderr
    assert stderr.strip() == f"error: terminated by {signal.Signals(signum).name}"
    assert _leftovers(tmp_path, out) == []


def test_a_second_writer_of_the_same_output_is_refused(tmp_path, bound):
    out = tmp_path / "deformed.usdc"
    first = _start(bound, out)
    try:
        _wait_for_writer(out, first)
        second = subprocess.run([sys.executable, "-m", "usd_somigliana.cli", "deform",
                                 str(bound), "--frames", "1:3", "-o", str(out)],
                                capture_output=True, text=True, timeout=120, check=False)
        assert second.returncode == 1
        assert "is being written by another process (host " in second.stderr
        assert f"pid {first.pid})" in second.stderr
        assert first.poll() is None                         # the first one goes on
    finally:
        first.send_signal(signal.SIGTERM)
        first.communicate(timeout=120)
    assert _leftovers(tmp_path, out) == []


def test_the_next_writer_removes_what_a_killed_run_left(tmp_path, bound):
    out = tmp_path / "deformed.usdc"
    proc = _start(bound, out)
    _wait_for_writer(out, proc)
    proc.kill()                                             # SIGKILL: nothing can clean up
    proc.communicate(timeout=120)
    assert [p for p in _leftovers(tmp_path, out) if ".tmp-" in p]   # it left its temporary
    result = subprocess.run([sys.executable, "-m", "usd_somigliana.cli", "deform", str(bound),
                             "--frames", "1:3", "-o", str(out)], capture_output=True,
                            text=True, timeout=120, check=False)
    assert result.returncode == 0, result.stderr
    assert _leftovers(tmp_path, out) == [out.name]


@pytest.mark.parametrize("layout", ["auto", "nested"])
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_stops_a_compressed_bind_promptly_and_leaves_nothing(tmp_path, signum,
                                                                       layout):
    """The compression threads stop at their next leaf (the nested build at its next kernel
    call): the bind exits with the signal's code, writes nothing and leaves no temporary
    file or lock."""
    scene = demo.write_demo_scene(tmp_path / "scene.usda", n_around=192, n_rows=300,
                                  n_rings=7, frames=2)
    out = tmp_path / "bind.usdc"
    cmd = [sys.executable, "-m", "usd_somigliana.cli", "bind", str(scene), "--cage",
           demo.CAGE_PATH, "--meshes", demo.LIMB_PATH, "--tolerance", "1e-5", "--min-ratio",
           "1", "--layout", layout, "-o", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for_writer(out, proc)
    time.sleep(1.0)                                  # inside the compression
    assert proc.poll() is None, "the bind ended before the signal"
    sent = time.monotonic()
    proc.send_signal(signum)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signum, stderr
    assert time.monotonic() - sent < 20.0             # a leaf or two, not the whole bind
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.usda"]


def test_ctrl_c_waits_for_the_next_check_point_and_a_second_one_stops_at_once():
    """Inside the command line's block a SIGINT is noted, not raised where it lands (a
    KeyboardInterrupt raised inside a callback from compiled code is printed and dropped,
    and the run went on); the next check point raises it, and a second SIGINT raises at once.
    Outside the block the handler from before is back."""
    import os

    from usd_somigliana.util.signals import check_terminated, terminate_on_signals

    before = signal.getsignal(signal.SIGINT)
    with terminate_on_signals():
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)                         # delivered: nothing raised here
        with pytest.raises(KeyboardInterrupt):
            check_terminated()
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1.0)
    assert signal.getsignal(signal.SIGINT) is before
    check_terminated()                           # the noted signal is forgotten


def test_a_signal_ignored_on_entry_stays_ignored():
    """nohup starts a job with SIGHUP ignored (a closed terminal must not stop it), a shell
    its background jobs with SIGINT ignored: inside the block they stay ignored."""
    import os

    from usd_somigliana.util.signals import check_terminated, terminate_on_signals

    before = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGHUP, signal.SIGINT)}
    try:
        with terminate_on_signals():
            assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
            os.kill(os.getpid(), signal.SIGHUP)
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
            check_terminated()                   # neither was noted
            assert signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        for s, handler in before.items():
            signal.signal(s, handler)
