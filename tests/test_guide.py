"""The user guide's walk-through runs as written: every ``$`` line of docs/guide.md's
``console`` blocks, in order, in an empty folder, each in a subprocess.

The first command is ``python examples/own_asset.py scene.usda``, which writes the scene a
DCC would export (a mesh and an animated closed cage in one file); the rest are
``usdsomigliana`` commands, run as ``python -m usd_somigliana.cli`` of this checkout. Every
command must exit 0 and write the output it names (``-o``, or the example's positional
argument); ``--plan`` writes nothing and must print its JSON plan.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

import usd_somigliana

ROOT = Path(__file__).resolve().parents[1]
GUIDE = ROOT / "docs" / "guide.md"
IMPORT_ROOT = str(Path(usd_somigliana.__file__).resolve().parents[1])

#: A fenced block: its info string and its body.
_FENCE = re.compile(r"^```(?P<info>[^\n`]*)\n(?P<body>.*?)^```\s*$", re.MULTILINE | re.DOTALL)


def guide_commands(text: str) -> list[list[str]]:
    """The ``$`` lines of the ``console`` blocks of ``text``, split as a shell would
    (a line ending in a backslash continues on the next)."""
    commands = []
    for block in _FENCE.finditer(text):
        if block.group("info").strip() != "console":
            continue
        lines = iter(block.group("body").splitlines())
        for line in lines:
            if not line.startswith("$ "):
                continue           # output shown in the block
            command = line[2:]
            while command.endswith("\\"):
                command = command[:-1] + next(lines, "")
            commands.append(shlex.split(command))
    return commands


def _subprocess_argv(words: list[str]) -> list[str]:
    """The argv that runs a guide command here: usdsomigliana as this checkout's module,
    an example script from the repository's examples/ folder."""
    if words[0] == "usdsomigliana":
        return [sys.executable, "-m", "usd_somigliana.cli", *words[1:]]
    if words[0] == "python" and len(words) > 1 and words[1].startswith("examples/"):
        return [sys.executable, str(ROOT / words[1]), *words[2:]]
    raise AssertionError(f"the guide's console blocks run only usdsomigliana and "
                         f"python examples/...; got: {shlex.join(words)}")


def _output(words: list[str]) -> str | None:
    """The file a guide command must leave behind, or None (--plan, info, check)."""
    if "--plan" in words:
        return None
    for flag in ("-o", "--out"):
        if flag in words:
            return words[words.index(flag) + 1]
    if words[0] == "python":
        return words[2]
    return None


def _environment() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        [IMPORT_ROOT] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    env.pop("COLUMNS", None)
    return env


def test_guide_commands_are_found():
    commands = guide_commands(GUIDE.read_text())
    assert commands[0][:2] == ["python", "examples/own_asset.py"]
    subcommands = {words[1] for words in commands if words[0] == "usdsomigliana"}
    # the walk-through goes from the export through check, bind, look, bake and the farm
    assert {"check", "bind", "info", "deform", "stitch"} <= subcommands
    for words in commands:
        _subprocess_argv(words)      # raises for a command the test could not run


def test_guide_parser_reads_continuations_and_skips_other_blocks():
    text = ("```console\n$ usdsomigliana info \\\n  a.usdc\nshown output\n```\n"
            "```sh\nusdsomigliana demo\n```\n")
    assert guide_commands(text) == [["usdsomigliana", "info", "a.usdc"]]


def test_guide_walkthrough_runs_in_order(tmp_path):
    # Every command runs even after one failed (a later one may not depend on it), so the
    # failure lists them all.
    env = _environment()
    failures = []
    for words in guide_commands(GUIDE.read_text()):
        result = subprocess.run(_subprocess_argv(words), cwd=tmp_path, env=env,
                                capture_output=True, text=True, timeout=600, check=False)
        shown = f"$ {shlex.join(words)}\n{result.stdout}{result.stderr}"
        output = _output(words)
        if result.returncode != 0:
            failures.append(f"exit {result.returncode}: {shown}")
        elif output is not None and not (tmp_path / output).is_file():
            failures.append(f"no {output}: {shown}")
        elif "--plan" in words:
            plan = json.loads(result.stdout)
            if not (plan["chunks"] and plan["stitch"]["command"]):
                failures.append(f"an empty plan: {shown}")
    assert not failures, "\n".join(failures)


@pytest.fixture
def moved_binding(tmp_path):
    """A binding copied to another folder without the scene it sublayers."""
    env = _environment()
    shot = tmp_path / "shot"
    shot.mkdir()
    for words in (["python", "examples/own_asset.py", "scene.usda", "--frames", "3"],
                  ["usdsomigliana", "bind", "scene.usda", "--cage", "/World/Cage",
                   "--meshes", "/World/Body", "--tolerance", "0", "-o", "bind.usdc"]):
        result = subprocess.run(_subprocess_argv(words), cwd=shot, env=env,
                                capture_output=True, text=True, timeout=600, check=False)
        assert result.returncode == 0, result.stderr
    moved = tmp_path / "moved"
    moved.mkdir()
    (moved / "bind.usdc").write_bytes((shot / "bind.usdc").read_bytes())
    return moved, env


def test_a_binding_moved_without_its_scene_is_an_error_naming_it(moved_binding):
    # The guide's "Publish" step: the layers find each other by relative paths, and a
    # binding whose scene is not where it says is refused, naming the missing layer.
    moved, env = moved_binding
    words = ["usdsomigliana", "deform", "bind.usdc", "--frames", "1:3", "-o", "deformed.usdc"]
    result = subprocess.run(_subprocess_argv(words), cwd=moved, env=env,
                            capture_output=True, text=True, timeout=600, check=False)
    assert result.returncode == 1, result.stderr
    assert "scene.usda" in result.stderr
    assert not (moved / "deformed.usdc").exists()


def test_readme_python_tour_runs(tmp_path):
    blocks = [b.group("body") for b in _FENCE.finditer((ROOT / "README.md").read_text())
              if b.group("info").strip() == "python"]
    assert len(blocks) == 1 and "us.deform" in blocks[0]
    result = subprocess.run([sys.executable, "-c", blocks[0]], cwd=tmp_path, env=_environment(),
                            capture_output=True, text=True, timeout=600, check=False)
    assert result.returncode == 0, result.stderr
