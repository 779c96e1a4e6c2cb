"""Turn a chunked bake's plan into farm jobs, for farms run by a manager instead of Dask.

``usdsomigliana deform INPUT --frames SPEC --chunk N --plan -o OUTPUT`` prints the chunk
commands and the stitch command as JSON. This script reads that plan and builds one job the
way render-farm managers take them: a layer of chunk tasks that may run in any order on any
node that sees the files, and a stitch task that depends on all of them. The submission
itself is a dictionary, shaped like an OpenCue job (layers of frames with a command each)
or a Deadline command-line job with a dependent job; replace :func:`submit` with your
manager's API call (``opencue.api.launchSpecAndWait``, ``Deadline.DeadlineConnect``...).

Without a farm at hand, ``--local`` runs the tasks here, in dependency order, as a farm
would (a task that fails stops the job, with its exit code).

Run::

    python examples/farm_submit.py bind.usdc --frames 1001:1240 --chunk 24 -o shot.usda \\
        [--local] [--name SHOT]
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys


def plan(input_path: str, frames: str, chunk: int, output: str) -> dict:
    """The plan JSON of ``usdsomigliana deform ... --plan`` (it creates the chunk folder)."""
    command = ["usdsomigliana", "deform", input_path, "--frames", frames, "--chunk",
               str(chunk), "--plan", "-o", output]
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    if result.returncode:
        raise SystemExit(f"planning failed: {result.stderr.strip()}")
    return json.loads(result.stdout)


def job(plan_: dict, name: str) -> dict:
    """A farm job: a 'bake' layer with one task per chunk and a 'stitch' layer after it."""
    return {
        "name": name,
        "layers": [
            {"name": "bake", "type": "cpu", "cores": 1,
             "tasks": [{"name": f"frames {c['frames']}", "command": c["command"]}
                       for c in plan_["chunks"]]},
            {"name": "stitch", "type": "cpu", "cores": 1, "depends_on": ["bake"],
             "tasks": [{"name": "stitch", "command": plan_["stitch"]["command"]}]},
        ],
    }


def submit(description: dict) -> None:
    """Stand-in for the manager's submission call: print what would be submitted."""
    for layer in description["layers"]:
        after = f" (after {', '.join(layer['depends_on'])})" if layer.get("depends_on") else ""
        print(f"layer {layer['name']}{after}: {len(layer['tasks'])} task(s)")
        for task in layer["tasks"]:
            print(f"  {task['name']}: {shlex.join(task['command'])}")


def run_locally(description: dict) -> int:
    """Run the job's tasks here, layer after layer; the first failing task's exit code."""
    for layer in description["layers"]:
        for task in layer["tasks"]:
            print(f"[{layer['name']}] {task['name']}", flush=True)
            code = subprocess.run(task["command"], check=False).returncode
            if code:
                print(f"task {task['name']} failed with exit code {code}", file=sys.stderr)
                return code
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("input")
    ap.add_argument("--frames", required=True)
    ap.add_argument("--chunk", type=int, required=True)
    ap.add_argument("-o", "--out", required=True)
    ap.add_argument("--name", default="usdsomigliana-bake")
    ap.add_argument("--local", action="store_true", help="run the tasks here, in order")
    args = ap.parse_args(argv)
    description = job(plan(args.input, args.frames, args.chunk, args.out), args.name)
    submit(description)
    return run_locally(description) if args.local else 0


if __name__ == "__main__":
    sys.exit(main())
