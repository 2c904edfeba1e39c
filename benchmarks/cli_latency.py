"""Latency of the short commands: ``trajbench evaluate`` of a tiny run and
``trajbench params --preset tiny``, against the fixed cost of their imports.

    python benchmarks/cli_latency.py --run RUN --split val [--compare-with /work/main]

Each command runs ``--repeats`` times as a fresh ``python -m trajbench`` subprocess
(what a user waits for), alternating with the references measured in the same run:
``python -c "import torch"`` and ``python -c "import torch, transformers.modeling_utils"``
(the imports every Traj-LLM model needs; the tiny preset's MiniLM backbone is a
transformers BertModel). ``--compare-with DIR`` also times the same commands with
``PYTHONPATH=DIR`` (another checkout: the code before a change), so before and after
share the machine's load. The median of each is reported, and its ratio to the
import reference. Writes ``benchmarks/results/cli-latency.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _wall(command: list[str], pythonpath: Path) -> float:
    env = {**os.environ, "PYTHONPATH": str(pythonpath), "HF_HUB_OFFLINE": "1"}
    env["TRANSFORMERS_OFFLINE"] = "1"
    started = time.perf_counter()
    subprocess.run(command, check=True, env=env, capture_output=True, cwd=ROOT)
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", type=Path, required=True, help="A finished tiny run.")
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
        ],  # fmt: skip
        "params --preset tiny": [python, "-m", "trajbench", "params", "--preset", "tiny"],
    }
    trees = {"this checkout": ROOT}
    if args.compare_with is not None:
        trees["compared checkout"] = args.compare_with.resolve()
    load_start = os.getloadavg()
    samples: dict[str, list[float]] = {}
    for _ in range(args.repeats):
        for name, command in commands.items():
            for tree, path in trees.items():
                if name.startswith("import") and tree != "this checkout":
                    continue
                key = name if name.startswith("import") else f"{name} ({tree})"
                samples.setdefault(key, []).append(_wall(command, path))
    medians = {key: statistics.median(values) for key, values in samples.items()}
    reference = medians["import torch + transformers"]
    results = {
        "what": "wall seconds of a fresh `python -m trajbench ...` subprocess, median of "
        f"{args.repeats}; ratio = median / median of `import torch, transformers.modeling_utils`",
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
        "seconds": samples,
        "median_seconds": medians,
        "ratio_to_import_reference": {k: v / reference for k, v in medians.items()},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    for key, value in medians.items():
        print(f"{key:45s} {value:6.2f} s  ({value / reference:.2f} x import reference)")


if __name__ == "__main__":
    main()
