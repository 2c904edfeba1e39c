"""Does the data path keep up with training? Collated samples/s against a training step's demand.

    python benchmarks/loader.py                       # realistic 30-scene shards (made if missing)
    python benchmarks/loader.py --shards DIR --split train
    python benchmarks/loader.py --paper-steps 0       # skip the (slow) paper training step

For each preset (``tiny`` batch 8, ``small`` batch 32, ``paper`` batch 132: the presets'
batch sizes) and each pair of caps (``max_agents`` / ``max_lanes``: 32/128, the
defaults, and 16/64, the real-data runs), on the same shards:

- **loader**: collated batches from :func:`trajbench.data.make_loader`, in samples/s,
  with 0 workers (collated in this process), 1 and 2 worker processes (DataLoader with
  a prefetch of 2 batches each), over ``--loader-seconds`` after the first batch (the
  worker start-up is reported apart, as ``first_batch_s``).
- **demand**: samples/s of one training step of that preset on the CPU (forward, loss,
  backward, AdamW step) on a real batch from the same shards and caps, median of
  ``--steps`` after one warm-up step. ``paper`` uses the ``random-gpt2`` backbone (the
  GPT-2 small architecture with random weights: speed does not depend on weight values)
  and, because one CPU step at its batch of 132 takes minutes, is timed at a batch of
  ``--paper-demand-batch`` (12) samples: CPU training is compute-bound, so its
  samples/s hardly depends on the batch size (a stated approximation).

Goal: loader >= 20x what a ``tiny`` step consumes. The ratio loader / demand
is reported per case. The loader runs while no training runs, so on a machine whose
cores training also uses, the ratio is an upper bound for workers > 0.
Writes ``benchmarks/results/loader.json`` with the load average at start and end.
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
from typing import Any

import torch

REPO = Path(__file__).resolve().parent.parent
RESULTS = Path(__file__).resolve().parent / "results" / "loader.json"
PRESET_BATCH = {"tiny": 8, "small": 32, "paper": 132}
CAPS = {"32/128": (32, 128), "16/64": (16, 64)}


def ensure_shards(work: Path, scenes: int) -> Path:
    """Shards of a realistic-density synthetic dataroot (generated and converted if missing)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from convert import ensure_dataroot

    dataroot, _, _ = ensure_dataroot(work, scenes, 0, "realistic")
    out = work / f"shards-realistic-{scenes}"
    if not (out / "manifest.json").is_file():
        subprocess.run(
            [sys.executable, "-m", "trajbench", "convert", str(dataroot), "--version",
             "v1.0-trainval", "--split", "all", "--out", str(out), "--workers", "2",
             "--no-progress"],
            check=True, cwd=REPO, stdout=subprocess.DEVNULL,
        )  # fmt: skip
    return out


def loader_rate(dataset: Any, batch: int, workers: int, seconds: float) -> dict[str, Any]:
    """Samples/s of make_loader(dataset, batch, workers) after its first batch (epochs repeat)."""
    from trajbench.data import make_loader

    loader = make_loader(dataset, batch, workers=workers, shuffle=True, seed=0, drop_last=True)
    start = time.perf_counter()
    iterator = iter(loader)
    next(iterator)
    first = time.perf_counter() - start
    samples, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for b in iterator:
            samples += b.size
            if time.perf_counter() - start >= seconds:
                break
        else:
            iterator = iter(loader)
    elapsed = time.perf_counter() - start
    del iterator, loader
    return {"workers": workers, "samples_per_s": samples / elapsed, "first_batch_s": first}


def demand_rate(preset_name: str, batch: Any, steps: int) -> dict[str, Any]:
    """Training samples/s of one preset's step on ``batch`` (CPU), median of ``steps``."""
    from trajllm import backbone_label, build_model, preset

    overrides: dict[str, Any] = {"backbone": "random-gpt2"} if preset_name == "paper" else {}
    config = preset(preset_name, **overrides)
    torch.manual_seed(0)
    model = build_model(config).train()
    trainable = [p for p in model.parameters() if p.requires_grad]
    optimiser = torch.optim.AdamW(trainable, lr=1e-3, weight_decay=0.01)
    times = []
    for i in range(steps + 1):
        start = time.perf_counter()
        optimiser.zero_grad(set_to_none=True)
        model.loss(batch)["total"].backward()
        optimiser.step()
        if i:
            times.append(time.perf_counter() - start)
    step = statistics.median(times)
    return {
        "samples_per_s": batch.size / step,
        "s_per_step_median": step,
        "steps": len(times),
        "backbone": backbone_label(config),
    }


def write_results(
    args: argparse.Namespace, shards: Path, rows: list[dict[str, Any]], load_start: Any
) -> None:
    """The results so far, with the machine's load average at the start and now."""
    payload = {
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(),
            "cuda": torch.cuda.get_device_name() if torch.cuda.is_available() else None,
            "load_average_at_start": load_start,
            "load_average_at_end": os.getloadavg(),
            "note": "no GPU on this machine: pin_memory not measured (make_loader refuses it "
            "without CUDA); wall rates depend on other load (load averages)",
        },
        "shards": str(shards),
        "split": args.split,
        "goal": "loader >= 20x the samples/s a tiny training step consumes",
        "results": rows,
    }
    args.results.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.results.with_name(f".{args.results.name}.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(payload, indent=2) + "\n")
    os.replace(tmp, args.results)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shards", type=Path, default=None)
    parser.add_argument("--split", default="train")
    parser.add_argument("--scenes", type=int, default=30, help="realistic dataroot if no --shards")
    parser.add_argument("--work", type=Path, default=Path("/tmp/trajbench-bench-convert"))
    parser.add_argument("--loader-seconds", type=float, default=3.0)
    parser.add_argument("--workers", default="0,1,2")
    parser.add_argument("--steps", type=int, default=5, help="timed steps, tiny and small")
    parser.add_argument("--paper-steps", type=int, default=1, help="timed steps, paper (0: skip)")
    parser.add_argument("--paper-demand-batch", type=int, default=12)
    parser.add_argument("--presets", default="tiny,small,paper")
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--threads", type=int, help="torch threads (default: torch's choice)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    from trajbench.data import ShardDataset

    load_start = os.getloadavg()
    shards = args.shards or ensure_shards(args.work, args.scenes)
    worker_counts = [int(w) for w in args.workers.split(",")]
    rows: list[dict[str, Any]] = []
    for caps_name, (max_agents, max_lanes) in CAPS.items():
        dataset = ShardDataset(shards, args.split, max_agents, max_lanes)
        for preset_name in args.presets.split(","):
            batch_size = PRESET_BATCH[preset_name]
            steps = args.paper_steps if preset_name == "paper" else args.steps
            row: dict[str, Any] = {
                "preset": preset_name,
                "caps": caps_name,
                "batch": batch_size,
                "samples_in_split": len(dataset),
                "loader": [
                    loader_rate(dataset, batch_size, w, args.loader_seconds) for w in worker_counts
                ],
            }
            if steps > 0:
                demand_batch = args.paper_demand_batch if preset_name == "paper" else batch_size
                batch = dataset.collate(dataset.samples[:demand_batch])
                row["batch_shape"] = {
                    "agents": int(batch.agent_mask.shape[1]),
                    "lanes": int(batch.lane_mask.shape[1]),
                }
                row["demand"] = demand_rate(preset_name, batch, steps)
                for entry in row["loader"]:
                    entry["ratio_to_demand"] = (
                        entry["samples_per_s"] / row["demand"]["samples_per_s"]
                    )
            else:
                row["demand"] = None
                row["demand_note"] = (
                    "training step not timed in this run (--paper-steps 0 / --steps 0): a CPU "
                    "step of this preset takes minutes on a loaded 2-core machine"
                )
            rows.append(row)
            write_results(args, shards, rows, load_start)  # after every case: a partial run counts
            best = max(row["loader"], key=lambda e: e["samples_per_s"])
            print(
                f"{preset_name} caps {caps_name} batch {batch_size}: loader "
                + ", ".join(f"{e['workers']}w {e['samples_per_s']:.0f}/s" for e in row["loader"])
                + (
                    f"; training step {row['demand']['samples_per_s']:.1f}/s; best ratio "
                    f"{best['ratio_to_demand']:.0f}x"
                    if row["demand"] is not None
                    else ""
                ),
                flush=True,
            )
    print(f"wrote {args.results}")


if __name__ == "__main__":
    main()
