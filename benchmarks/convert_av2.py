"""The AV2 case of ``benchmarks/convert.py``: ``trajbench convert --source av2`` against
the ``av2`` package's bare load of the same scenarios, and its memory at two sizes.

    python benchmarks/convert.py --case av2 [--av2-scenarios 300] [--repeats 2]

1. ``trajbench synth --format av2`` datasets of ``--av2-scenarios`` train scenarios and of
   a quarter as many (``trajbench.converters.av2.synthetic``, reused under ``--work`` while their
   ``SYNTHETIC.json`` matches).
2. Interleaved, ``--repeats`` times on the large dataset, each in a fresh subprocess of
   one process (so every rate is per core):
   - **trajbench**: ``python -m trajbench convert --source av2 ROOT --out OUT --workers 1``,
     from the interpreter's start to the manifest (every scenario read, every sample,
     lane map, shard, map file and the manifest written);
   - **av2 bare load**: for every scenario folder ``load_argoverse_scenario_parquet`` and
     ``ArgoverseStaticMap.from_json``, nothing else; its whole process, and the loop alone
     (without the interpreter start and the imports: the comparison most generous to av2).
   Rates are scenarios per wall second and per CPU second; the best repeat of each side
   (the least disturbed by the other agents on the machine) and every repeat are kept.
3. The conversion of the small dataset too: the peak summed PSS of the process tree on
   both sizes (streaming, one shard of scenarios at a time, keeps it flat in the number
   of scenarios), and the marginal CPU cost per scenario,
   ``(cpu_large - cpu_small) / (n_large - n_small)`` (the interpreter start and the
   imports cancel), beside the bare load loop's ``loop_cpu_s / n``.

4. With ``--before CHECKOUT`` (another trajbench tree, e.g. ``main``), the same conversion
   by that checkout (``PYTHONPATH`` and working folder set to it), interleaved with the
   other two in every repeat: its wall and CPU time, and both outputs' shard bytes (the
   sum the manifest lists), as ratios ``before / this``.

Writes ``benchmarks/results/convert-av2.json`` with the load average at the start and the
end of every run.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import sys
import time
from pathlib import Path
from typing import Any

from convert import run_measured  # benchmarks/ is the script's folder


def ensure_av2_dataset(work: Path, scenarios: int, seed: int) -> tuple[Path, float | None]:
    """The synthetic AV2 dataset of ``scenarios`` train scenarios under ``work``; the
    seconds it took to write (None: reused)."""
    from trajbench.converters.av2.synthetic import Av2SynthConfig, write_av2_dataset

    root = work / f"av2-{scenarios}-seed{seed}"
    marker = root / "SYNTHETIC.json"
    wanted = {"train": scenarios, "val": 0, "test": 0}
    if marker.is_file():
        written = json.loads(marker.read_text())
        if written.get("seed") == seed and written.get("scenarios") == wanted:
            return root, None
    if root.exists():
        shutil.rmtree(root)
    start = time.perf_counter()
    write_av2_dataset(root, Av2SynthConfig(train=scenarios, val=0, test=0, seed=seed))
    return root, time.perf_counter() - start


def av2_bare_load_main(root: Path) -> None:
    """The av2 reference (run as a subprocess): load every scenario and its map; prints
    one JSON line of timings."""
    import_start, import_cpu = time.perf_counter(), time.process_time()
    from av2.datasets.motion_forecasting.scenario_serialization import (
        load_argoverse_scenario_parquet,
    )
    from av2.map.map_api import ArgoverseStaticMap

    import_s, import_cpu_s = time.perf_counter() - import_start, time.process_time() - import_cpu
    folders = sorted(
        p for split in sorted(root.iterdir()) if split.is_dir() for p in split.iterdir()
    )
    start, cpu_start = time.perf_counter(), time.process_time()
    tracks = lanes = 0
    for folder in folders:
        scenario = load_argoverse_scenario_parquet(folder / f"scenario_{folder.name}.parquet")
        static_map = ArgoverseStaticMap.from_json(folder / f"log_map_archive_{folder.name}.json")
        tracks += len(scenario.tracks)
        lanes += len(static_map.vector_lane_segments)
    print(
        json.dumps(
            {
                "scenarios": len(folders),
                "import_s": import_s,
                "import_cpu_s": import_cpu_s,
                "loop_s": time.perf_counter() - start,
                "loop_cpu_s": time.process_time() - cpu_start,
                "tracks": tracks,
                "lane_segments": lanes,
            }
        )
    )


def _ours(root: Path, out: Path, checkout: Path | None = None) -> dict[str, Any]:
    """The conversion by this tree, or by ``checkout`` (its PYTHONPATH and folder)."""
    if out.exists():
        shutil.rmtree(out)
    command = [sys.executable, "-m", "trajbench", "convert", "--source", "av2", str(root)]
    command += ["--out", str(out), "--workers", "1", "--no-progress"]
    if checkout is None:
        run = run_measured(command)
    else:
        environment = {**os.environ, "PYTHONPATH": str(checkout)}
        run = run_measured(command, env=environment, cwd=checkout)
    splits = json.loads(run.pop("stdout"))["splits"]
    run["samples"] = sum(v["samples"] for v in splits.values())
    manifest = json.loads((out / "manifest.json").read_text())
    run["shard_bytes"] = sum(e["bytes"] for v in manifest["shards"].values() for e in v)
    run["float_type"] = manifest.get("float_type", "float32")
    return run


def _reference(root: Path) -> dict[str, Any]:
    run = run_measured(
        [sys.executable, str(Path(__file__).resolve()), "--_av2_reference", str(root)]
    )
    run.update(json.loads(run.pop("stdout").strip().splitlines()[-1]))
    return run


def av2_case(
    work: Path, scenarios: int, repeats: int, seed: int, results: Path, before: Path | None = None
) -> None:
    """Module docstring, steps 1-4."""
    work.mkdir(parents=True, exist_ok=True)
    load_start = os.getloadavg()
    large, large_s = ensure_av2_dataset(work, scenarios, seed)
    small, small_s = ensure_av2_dataset(work, max(1, scenarios // 4), seed)
    ours_runs, reference_runs, before_runs = [], [], []
    for repeat in range(repeats):
        if before is not None:
            before_runs.append(_ours(large, work / "av2-shards-before", before.resolve()))
        ours_runs.append(_ours(large, work / "av2-shards"))
        reference_runs.append(_reference(large))
        o, r = ours_runs[-1], reference_runs[-1]
        print(
            f"repeat {repeat}: trajbench {o['wall_s']:.1f} s wall / {o['cpu_s']:.1f} CPU-s, "
            f"av2 bare load {r['wall_s']:.1f} s whole / {r['loop_s']:.1f} s loop "
            f"({r['loop_cpu_s']:.1f} CPU-s); load average {o['load_average'][0]:.1f}",
            flush=True,
        )
    small_n = max(1, scenarios // 4)
    small_runs = [_ours(small, work / "av2-shards-small") for _ in range(repeats)]
    small_run = min(small_runs, key=lambda run: run["cpu_s"])
    n = scenarios
    best_ours = min(ours_runs, key=lambda run: run["wall_s"])
    best_ref = min(reference_runs, key=lambda run: run["wall_s"])

    def rates(wall: float, cpu: float) -> dict[str, float]:
        return {"scenarios_per_s": n / wall, "scenarios_per_cpu_s": n / cpu}

    result = {
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "note": "shared by several agents: wall times depend on the load average; CPU times less",
        },
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "load_average_run": {"start": load_start, "end": os.getloadavg()},
        "dataset": {
            "generator": "trajbench synth --format av2 (trajbench.converters.av2.synthetic)",
            "scenarios": n,
            "small_scenarios": max(1, scenarios // 4),
            "seed": seed,
            "generated_s": {"large": large_s, "small": small_s},
        },
        "trajbench": {
            "command": "python -m trajbench convert --source av2 ROOT --out OUT --workers 1",
            "best": {**rates(best_ours["wall_s"], best_ours["cpu_s"]), **best_ours},
            "repeats": ours_runs,
        },
        "av2_bare_load": {
            "method": "load_argoverse_scenario_parquet + ArgoverseStaticMap.from_json per scenario",
            "best_whole_process": rates(best_ref["wall_s"], best_ref["cpu_s"]),
            "best_loop_only": rates(best_ref["loop_s"], best_ref["loop_cpu_s"]),
            "best": best_ref,
            "repeats": reference_runs,
        },
        "ratio_wall_vs_av2_whole_process": best_ref["wall_s"] / best_ours["wall_s"],
        "ratio_wall_vs_av2_loop_only": best_ref["loop_s"] / best_ours["wall_s"],
        "ratio_cpu_vs_av2_whole_process": best_ref["cpu_s"] / best_ours["cpu_s"],
        "ratio_cpu_vs_av2_loop_only": best_ref["loop_cpu_s"] / best_ours["cpu_s"],
        "marginal_cpu_ms_per_scenario": {
            "trajbench": 1000
            * (min(r["cpu_s"] for r in ours_runs) - small_run["cpu_s"])
            / (n - small_n),
            "av2_bare_load_loop": 1000 * min(r["loop_cpu_s"] for r in reference_runs) / n,
            "rule": "trajbench: (least cpu_s at n - least cpu_s at n/4) / (3n/4); av2: least "
            "loop_cpu_s / n",
        },
        "trajbench_small": {"scenarios": small_n, "repeats": small_runs},
        "memory": {
            "peak_tree_pss_mb": {
                str(max(1, scenarios // 4)): small_run["peak_tree_pss_mb"],
                str(n): best_ours["peak_tree_pss_mb"],
            },
            "peak_tree_pss_mb_every_large_repeat": [r["peak_tree_pss_mb"] for r in ours_runs],
        },
    }
    if before is not None:
        best_before = min(before_runs, key=lambda run: run["wall_s"])
        result["before"] = {
            "checkout": str(before),
            "best": {**rates(best_before["wall_s"], best_before["cpu_s"]), **best_before},
            "repeats": before_runs,
            "ratio_wall_before_over_this": best_before["wall_s"] / best_ours["wall_s"],
            "ratio_cpu_before_over_this": min(r["cpu_s"] for r in before_runs)
            / min(r["cpu_s"] for r in ours_runs),
            "ratio_shard_bytes_this_over_before": best_ours["shard_bytes"]
            / best_before["shard_bytes"],
        }
    results.parent.mkdir(parents=True, exist_ok=True)
    results.write_text(json.dumps(result, indent=2) + "\n")
    print(
        f"trajbench {n / best_ours['wall_s']:.0f} scenarios/s ({n / best_ours['cpu_s']:.0f} per "
        f"CPU-s); av2 bare load {n / best_ref['loop_s']:.0f} scenarios/s loop only "
        f"({n / best_ref['wall_s']:.0f} whole process); ratio "
        f"{result['ratio_wall_vs_av2_loop_only']:.2f}x (loop only), "
        f"{result['ratio_wall_vs_av2_whole_process']:.2f}x (whole); peak PSS "
        f"{result['memory']['peak_tree_pss_mb']}; wrote {results}",
        flush=True,
    )


if __name__ == "__main__" and sys.argv[1:2] == ["--_av2_reference"]:
    av2_bare_load_main(Path(sys.argv[2]))
