"""Latency of the short commands: ``trajbench evaluate`` of a tiny run,
``trajbench params --preset tiny``, ``--help`` and ``--version``, against the fixed cost
of their imports.

    python benchmarks/cli_latency.py --run RUN --shards SHARDS --split val \
        [--compare-with /work/main]

Each command runs ``--repeats`` times as a fresh ``python -m trajbench`` subprocess
(what a user waits for), alternating with the references measured in the same run:
``python -c "import torch"`` and ``python -c "import torch, transformers.modeling_utils"``
(what loading a Hugging Face model imports: the GPT-2 backbones need it, the plain-torch
MiniLM of the tiny preset does not, :mod:`trajllm.backbone_bert`). ``--compare-with DIR`` also times the same commands with ``PYTHONPATH=DIR``
(another checkout: the code before a change), so before and after share the machine's
load. Two clocks per subprocess: wall seconds, and CPU seconds (user + sys of the child,
from ``resource.getrusage(RUSAGE_CHILDREN)``), which a loaded machine inflates much less.
The median of each is reported, with its ratio to the median of the same clock of
``import torch``. ``evaluate`` writes into RUN, so pass a copy. Writes
``benchmarks/results/cli-latency.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _cpu_of_children() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _timed(command: list[str], pythonpath: Path) -> tuple[float, float]:
    """(wall seconds, CPU seconds) of one subprocess."""
    env = {**os.environ, "PYTHONPATH": str(pythonpath), "HF_HUB_OFFLINE": "1"}
    env["TRANSFORMERS_OFFLINE"] = "1"
    cpu = _cpu_of_children()
    started = time.perf_counter()
    # run from the tree itself: ``python -m`` puts the working directory ahead of PYTHONPATH
    subprocess.run(command, check=True, env=env, capture_output=True, cwd=pythonpath)
    return time.perf_counter() - started, _cpu_of_children() - cpu


def _write(
    args: argparse.Namespace,
    trees: dict[str, Path],
    wall: dict[str, list[float]],
    cpu: dict[str, list[float]],
    rounds: int,
    load_start: tuple[float, float, float],
) -> tuple[dict[str, float], dict[str, float]]:
    """Write the results JSON of the rounds so far; returns the wall and CPU medians."""
    medians = {key: statistics.median(values) for key, values in wall.items()}
    cpu_medians = {key: statistics.median(values) for key, values in cpu.items()}
    reference, cpu_reference = medians["import torch"], cpu_medians["import torch"]
    results = {
        "what": "wall and CPU (user + sys) seconds of a fresh `python -m trajbench ...` "
        f"subprocess, median of {rounds} rounds; ratio = median / median of the same clock "
        "of `python -c 'import torch'` in the same run",
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "load_average_start": load_start,
            "load_average_end": os.getloadavg(),
        },  # fmt: skip
        "run": str(args.run),
        "split": args.split,
        "trees": {k: str(v) for k, v in trees.items()},
        "shards": None if args.shards is None else str(args.shards),
        "wall_seconds": wall,
        "cpu_seconds": cpu,
        "median_wall_seconds": medians,
        "median_cpu_seconds": cpu_medians,
        "wall_ratio_to_import_torch": {k: v / reference for k, v in medians.items()},
        "cpu_ratio_to_import_torch": {k: v / cpu_reference for k, v in cpu_medians.items()},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    return medians, cpu_medians


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", type=Path, required=True, help="A finished tiny run (a copy).")
    parser.add_argument("--shards", type=Path, default=None, help="Its shards (default: its own).")
    parser.add_argument("--split", default="val")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--compare-with", type=Path, default=None)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks/results/cli-latency.json")
    args = parser.parse_args()
    python = sys.executable
    commands = {
        "import torch": [python, "-c", "import torch"],
        "import torch + transformers": [python, "-c", "import torch, transformers.modeling_utils"],
        "evaluate": [
            python,
            "-m",
            "trajbench",
            "evaluate",
            "--run",
            str(args.run),
            "--split",
            args.split,
            "--threads",
            "1",
            *(["--shards", str(args.shards)] if args.shards else []),
        ],  # fmt: skip
        "params --preset tiny": [python, "-m", "trajbench", "params", "--preset", "tiny"],
        "--help": [python, "-m", "trajbench", "--help"],
        "--version": [python, "-m", "trajbench", "--version"],
    }
    trees = {"this checkout": ROOT}
    if args.compare_with is not None:
        trees["compared checkout"] = args.compare_with.resolve()
    load_start = os.getloadavg()
    wall: dict[str, list[float]] = {}
    cpu: dict[str, list[float]] = {}
    for done in range(1, args.repeats + 1):
        for name, command in commands.items():
            for tree, path in trees.items():
                if name.startswith("import") and tree != "this checkout":
                    continue
                key = name if name.startswith("import") else f"{name} ({tree})"
                seconds, cpu_seconds = _timed(command, path)
                wall.setdefault(key, []).append(seconds)
                cpu.setdefault(key, []).append(cpu_seconds)
        # written after every round, so a run stopped early keeps its finished rounds
        medians, cpu_medians = _write(args, trees, wall, cpu, done, load_start)
    reference, cpu_reference = medians["import torch"], cpu_medians["import torch"]
    for key, value in medians.items():
        print(
            f"{key:42s} wall {value:6.2f} s ({value / reference:4.2f} x)  "
            f"CPU {cpu_medians[key]:6.2f} s ({cpu_medians[key] / cpu_reference:4.2f} x import torch)"
        )


if __name__ == "__main__":
    main()
