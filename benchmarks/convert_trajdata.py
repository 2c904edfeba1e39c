"""The trajdata case of ``benchmarks/convert.py`` (``--trajdata``): trajbench against trajdata.

    nice -n 5 python benchmarks/convert.py --trajdata --workers 1   # seed 0
    python benchmarks/convert.py --trajdata                         # 2 workers

trajdata 1.4.0 (NVlabs, ``trajdata[nusc]``) runs from its own venv
(``--trajdata-python``, default /work/venvs/trajdata/bin/python: ``python3 -m venv``,
``pip install torch==2.13.0`` first, then ``pip install "trajdata[nusc]==1.4.0"``); it
is never a trajbench dependency. Two shims, in the trajdata child process only, before
it imports trajdata: its nuScenes devkit (1.1.9) calls
``plt.style.use("seaborn-whitegrid")``, a style current matplotlib names
``seaborn-v0_8-whitegrid``, so the old name is registered as an alias; and trajdata
calls ``np.string_``, which numpy 2 removed, so ``np.bytes_`` is bound to that name.
Every child process runs its numerical libraries on one thread (:data:`ONE_THREAD`,
``torch.set_num_threads(1)``). See :func:`trajdata_case` for what is measured; writes
``benchmarks/results/convert-trajdata.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import sys
import time
from pathlib import Path
from typing import Any

TRAJDATA_PYTHON = Path("/work/venvs/trajdata/bin/python")
TRAJDATA_RESULTS = Path(__file__).resolve().parent / "results" / "convert-trajdata.json"
TRAJDATA_BATCH = 64
TRAJDATA_MINI_SCENES = 10  # every scene of v1.0-mini
HISTORY_S, FUTURE_S, NEIGHBOUR_RADIUS_M = 2.0, 6.0, 50.0
# every child process runs its numerical libraries on one thread
ONE_THREAD = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


def _own_peak_rss_mb() -> float:
    """Peak RSS of this process and its finished children (Linux reports KB)."""
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return max(own, kids) / 1024


def trajdata_main(dataroot: Path, cache: Path, workers: int, batch: int) -> None:
    """trajdata's side (run in the trajdata venv): cache build, first batch, one pass.

    ``UnifiedDataset(["nusc_mini"], centric="agent", desired_dt=0.5, history 2 s, future
    6 s (both exactly), only_predict=[VEHICLE], 50 m interaction distance for every pair
    of types, incl_vector_map=True)`` over a fresh cache folder; the cache build (scenes
    and maps) is the constructor. Prints one JSON line.
    """
    from collections import defaultdict

    import matplotlib.style as mstyle

    if "seaborn-whitegrid" not in mstyle.library:
        mstyle.library["seaborn-whitegrid"] = mstyle.library["seaborn-v0_8-whitegrid"]
        mstyle.available[:] = sorted(mstyle.library)
    import numpy as np

    if not hasattr(np, "string_"):  # trajdata 1.4.0 names np.string_, gone in numpy 2
        np.string_ = np.bytes_  # type: ignore[attr-defined]
    import torch
    from torch.utils.data import DataLoader
    from trajdata import AgentType, UnifiedDataset

    torch.set_num_threads(1)

    start = time.perf_counter()
    cpu0 = time.process_time()
    dataset = UnifiedDataset(
        desired_data=["nusc_mini"],
        centric="agent",
        desired_dt=0.5,
        history_sec=(HISTORY_S, HISTORY_S),
        future_sec=(FUTURE_S, FUTURE_S),
        only_predict=[AgentType.VEHICLE],
        agent_interaction_distances=defaultdict(lambda: NEIGHBOUR_RADIUS_M),
        incl_vector_map=True,
        num_workers=workers,
        cache_location=str(cache),
        data_dirs={"nusc_mini": str(dataroot)},
        verbose=False,
    )
    built = time.perf_counter() - start
    built_cpu = time.process_time() - cpu0
    loader = DataLoader(
        dataset, batch_size=batch, shuffle=False, collate_fn=dataset.get_collate_fn(), num_workers=0
    )
    iterator = iter(loader)
    first = next(iterator)
    first_batch = time.perf_counter() - start
    samples, t_iter, cpu_iter = len(first.agent_name), time.perf_counter(), time.process_time()
    for item in iterator:
        samples += len(item.agent_name)
    iterate = time.perf_counter() - t_iter
    print(
        json.dumps(
            {
                "samples": samples,
                "dataset_len": len(dataset),
                "cache_build_s": built,
                "cache_build_cpu_s": built_cpu,
                "first_batch_s": first_batch,
                "pass_s": iterate + (first_batch - built),
                "pass_cpu_s": time.process_time() - cpu_iter + (cpu_iter - cpu0 - built_cpu),
                "cpu_s_in_process": time.process_time() - cpu0,
                "peak_rss_mb": _own_peak_rss_mb(),
            }
        )
    )


def trajbench_iterate_main(shards: Path, batch: int) -> None:
    """trajbench's side of the pass: every sample of every split through ``make_loader``
    (collated in this process, as trajdata's DataLoader with 0 workers). Prints one JSON line."""
    import torch

    from trajbench.data import ShardDataset, make_loader
    from trajbench.schema.manifest import Manifest

    torch.set_num_threads(1)
    start, cpu0 = time.perf_counter(), time.process_time()
    samples, first_batch = 0, None
    for split in Manifest.read(shards).split_names(shards):
        dataset = ShardDataset(shards, split)
        for item in make_loader(dataset, batch, workers=0):
            samples += item.size
            if first_batch is None:
                first_batch = time.perf_counter() - start
    total = time.perf_counter() - start
    print(
        json.dumps(
            {
                "samples": samples,
                "first_batch_s": first_batch,
                "pass_s": total,
                "pass_cpu_s": time.process_time() - cpu0,
                "peak_rss_mb": _own_peak_rss_mb(),
            }
        )
    )


def ensure_mini_dataroot(work: Path, seed: int) -> tuple[Path, dict[str, Any]]:
    """A realistic-density v1.0-mini synthetic dataroot (all 10 mini scenes) under ``work``."""
    root = work / f"synthetic-realistic-mini-seed{seed}"
    marker = root / "SYNTHETIC.json"
    sample_data = root / "v1.0-mini" / "sample_data.json"
    if marker.is_file() and sample_data.is_file() and sample_data.stat().st_size > 3:
        summary = json.loads(marker.read_text())  # (a dataroot without sensor records is rewritten)
        if summary.get("seed") == seed and summary.get("version") == "v1.0-mini":
            return root, summary
    if root.exists():
        shutil.rmtree(root)
    from trajbench.converters.synthetic import density_config, write_dataroot

    config = density_config(
        "realistic", scenes=TRAJDATA_MINI_SCENES, seed=seed, version="v1.0-mini"
    )
    write_dataroot(root, config)
    return root, json.loads(marker.read_text())


def trajdata_case(args: argparse.Namespace) -> None:
    """trajbench against trajdata on one realistic v1.0-mini dataroot, in one run.

    1. time to first batch: ``trajbench convert`` (``--workers W``) then the first batch
       of the loader, against trajdata's cache build (``num_workers=W``) then its first
       batch; 2. one pass over every sample of each side's own definition (trajbench:
       the prediction split's entries, converted; trajdata: every vehicle agent-timestep
       with 2 s of history and 6 s of future), batch 64, collated in the measuring
       process; 3. peak memory (RSS of each process, summed PSS of its tree). trajdata
       counts far more samples than the prediction split, so rates are per sample.
    """
    from convert import nuscenes_convert_command, run_measured

    python = Path(args.trajdata_python)
    if not python.is_file():
        raise SystemExit(
            f"{python}: no trajdata venv (see the trajdata section of benchmarks/README.md)"
        )
    args.work.mkdir(parents=True, exist_ok=True)
    run_load_start = os.getloadavg()
    dataroot, summary = ensure_mini_dataroot(args.work, args.seed)
    w, batch = args.workers, TRAJDATA_BATCH
    shards = args.work / "shards-trajdata-case"
    cache = args.work / "trajdata-cache"
    for folder in (shards, cache):
        if folder.exists():
            shutil.rmtree(folder)
    me = str(Path(__file__).resolve().with_name("convert.py"))
    env = {**os.environ, **ONE_THREAD}
    convert = run_measured(nuscenes_convert_command(dataroot, "v1.0-mini", shards, w), env)
    converted = sum(v["samples"] for v in json.loads(convert["stdout"])["splits"].values())
    ours_iter = run_measured(
        [sys.executable, me, "--_trajbench-iterate", str(shards), "--workers", str(w)], env
    )
    ours = json.loads(ours_iter["stdout"].strip().splitlines()[-1])
    theirs_run = run_measured(
        [
            str(python),
            me,
            "--_trajdata",
            str(dataroot),
            "--trajdata-cache",
            str(cache),
            "--workers",
            str(w),
        ],
        env,
    )
    theirs = json.loads(theirs_run["stdout"].strip().splitlines()[-1])

    ours_prep_s = convert["wall_s"]
    ours_first_s = ours_prep_s + ours["first_batch_s"]
    their_prep_s = theirs["cache_build_s"]
    ours_prep_rate = converted / ours_prep_s / w
    their_prep_rate = theirs["samples"] / their_prep_s / w
    ours_iter_rate = ours["samples"] / ours["pass_s"]
    their_iter_rate = theirs["samples"] / theirs["pass_s"]
    # per CPU second: what one core does, whatever else shares the machine
    ours_prep_cpu_rate = converted / convert["cpu_s"]
    their_prep_cpu_rate = theirs["samples"] / theirs["cache_build_cpu_s"]
    ours_iter_cpu_rate = ours["samples"] / ours["pass_cpu_s"]
    their_iter_cpu_rate = theirs["samples"] / theirs["pass_cpu_s"]
    result = {
        "what": "trajbench against trajdata 1.4.0 on one synthetic realistic-density v1.0-mini "
        "dataroot, one run, same cores; rates are per sample (the two count samples differently)",
        "command": f"python benchmarks/convert.py --trajdata --workers {w} --seed {args.seed}",
        "date": time.strftime("%Y-%m-%d"),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
        "load_average_run": {"start": run_load_start, "end": os.getloadavg()},
        "dataroot": {
            "version": "v1.0-mini",
            "density": "realistic",
            "scenes": summary["scenes"],
            "keyframes": summary["samples"],
            "annotations": summary["annotations"],
            "seed": args.seed,
        },
        "workers": w,
        "threads_per_process": 1,
        "nice": os.nice(0),
        "batch_size": batch,
        "sample_definitions": {
            "trajbench": "prediction_scenes.json entries (moving vehicles with 6 s of future; "
            "history up to 2 s), neighbours within 50 m, lanes in the agent crop",
            "trajdata": "every vehicle agent-timestep with exactly 2 s of history and 6 s of "
            "future (UnifiedDataset centric='agent', only_predict=[VEHICLE]), neighbours within "
            "50 m, vector map",
        },
        "trajbench": {
            "samples": converted,
            "convert_wall_s": ours_prep_s,
            "convert_cpu_s": convert["cpu_s"],
            "time_to_first_batch_s": ours_first_s,
            "convert_samples_per_s_per_core": ours_prep_rate,
            "convert_samples_per_cpu_s": ours_prep_cpu_rate,
            "pass_s": ours["pass_s"],
            "pass_samples": ours["samples"],
            "pass_samples_per_s": ours_iter_rate,
            "pass_cpu_s": ours["pass_cpu_s"],
            "pass_samples_per_cpu_s": ours_iter_cpu_rate,
            "peak_rss_mb": {"convert": None, "pass": ours["peak_rss_mb"]},
            "peak_tree_pss_mb": {
                "convert": convert["peak_tree_pss_mb"],
                "pass": ours_iter["peak_tree_pss_mb"],
            },
        },
        "trajdata": {
            "samples": theirs["samples"],
            "dataset_len": theirs["dataset_len"],
            "cache_build_s": their_prep_s,
            "time_to_first_batch_s": theirs["first_batch_s"],
            "cache_build_cpu_s": theirs["cache_build_cpu_s"],
            "cache_samples_per_s_per_core": their_prep_rate,
            "cache_samples_per_cpu_s": their_prep_cpu_rate,
            "pass_s": theirs["pass_s"],
            "pass_samples_per_s": their_iter_rate,
            "pass_cpu_s": theirs["pass_cpu_s"],
            "pass_samples_per_cpu_s": their_iter_cpu_rate,
            "peak_rss_mb": theirs["peak_rss_mb"],
            "peak_tree_pss_mb": theirs_run["peak_tree_pss_mb"],
            "wall_s_whole_process": theirs_run["wall_s"],
        },
        "ratios": {
            "conversion_per_sample": ours_prep_rate / their_prep_rate,
            "iteration_per_sample": ours_iter_rate / their_iter_rate,
            "conversion_per_sample_cpu": ours_prep_cpu_rate / their_prep_cpu_rate,
            "iteration_per_sample_cpu": ours_iter_cpu_rate / their_iter_cpu_rate,
            "time_to_first_batch": theirs["first_batch_s"] / ours_first_s,
            "peak_tree_pss": theirs_run["peak_tree_pss_mb"]
            / max(convert["peak_tree_pss_mb"], ours_iter["peak_tree_pss_mb"]),
        },
        "goal": "trajbench >= 10x trajdata per sample for conversion, no slower for iteration",
    }
    r = result["ratios"]
    print(
        f"trajbench: convert {converted} samples in {ours_prep_s:.1f} s on {w} cores "
        f"({ours_prep_rate:.1f} samples/s/core), first batch after {ours_first_s:.1f} s, "
        f"pass {ours_iter_rate:.0f} samples/s; trajdata: cache {theirs['samples']} samples in "
        f"{their_prep_s:.1f} s ({their_prep_rate:.1f} samples/s/core), first batch after "
        f"{theirs['first_batch_s']:.1f} s, pass {their_iter_rate:.0f} samples/s; ratios: "
        f"conversion {r['conversion_per_sample']:.1f}x, iteration {r['iteration_per_sample']:.1f}x, "
        f"first batch {r['time_to_first_batch']:.1f}x, peak PSS {r['peak_tree_pss']:.1f}x",
        flush=True,
    )
    args.trajdata_results.parent.mkdir(parents=True, exist_ok=True)
    args.trajdata_results.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.trajdata_results}")


def add_trajdata_arguments(parser: argparse.ArgumentParser) -> None:
    """The trajdata case's options (``--trajdata``) and its hidden child-process entries."""
    parser.add_argument("--trajdata", action="store_true", help="run the trajdata case only")
    parser.add_argument("--trajdata-python", type=Path, default=TRAJDATA_PYTHON)
    parser.add_argument("--trajdata-results", type=Path, default=TRAJDATA_RESULTS)
    parser.add_argument("--trajdata-cache", type=Path, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--_trajdata", type=Path, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--_trajbench-iterate", type=Path, default=None, help=argparse.SUPPRESS)


def run_trajdata_entries(args: argparse.Namespace) -> bool:
    """Run the trajdata case or one of its child processes if asked; True if one ran."""
    if args._trajdata is not None:
        trajdata_main(args._trajdata, args.trajdata_cache, args.workers, TRAJDATA_BATCH)
    elif args._trajbench_iterate is not None:
        trajbench_iterate_main(args._trajbench_iterate, TRAJDATA_BATCH)
    elif args.trajdata:
        trajdata_case(args)
    else:
        return False
    return True
