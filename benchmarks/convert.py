"""nuScenes conversion speed and memory: `trajbench convert` against the devkit path.

    python benchmarks/convert.py                    # 850 realistic scenes (trainval-sized)
    python benchmarks/convert.py --scenes 30        # smaller
    python benchmarks/convert.py --density light --reference-samples 1000

1. A synthetic nuScenes-format dataroot (``trajbench.converters.synthetic``, the official scene
   names; ``--scenes 850`` = every train and val scene; ``--density realistic`` (the
   default) = real trainval's ~35 annotations per keyframe on city maps covering the
   real canvases) is generated once under ``--work`` and reused while its
   ``SYNTHETIC.json`` matches. Its ``SYNTHETIC_STATS.json`` (annotations per keyframe,
   category shares, lanes and connectors per km2, JSON sizes, beside real trainval's)
   goes into the results.
2. **trajbench**: ``python -m trajbench convert DATAROOT --split all --workers W`` in a
   subprocess into a fresh folder: every sample of train, train_val and val, from
   reading the JSON tables to the last shard, maps and manifest. Wall time, the peak
   RSS of the largest process (``resource.getrusage(RUSAGE_CHILDREN).ru_maxrss``: the
   converter and its workers), and the peak summed PSS of the process tree, sampled
   every 0.1 s from ``/proc`` (PSS shares copy-on-write pages out fairly, so the sum
   is the memory the conversion really holds).
3. **devkit reference**, the way published preprocessors (PGP, LAformer) do it, in a
   subprocess: ``NuScenes(...)`` + ``PredictHelper`` + one ``NuScenesMap`` per location,
   then per sample ``get_past_for_agent`` (2 s) and ``get_future_for_agent`` (6 s) in
   the agent frame, ``get_past_for_sample`` (every agent's 2 s past, the neighbours),
   ``get_records_in_radius(x, y, 80 m, [lane, lane_connector])`` (PGP's radius: the
   largest extent of the [-50, 50] x [-20, 80] crop) and ``discretize_lanes`` at
   1 m, each lane moved into the agent frame. It is timed on ``--reference-samples``
   entries spread evenly over all splits (the full run takes far too long), and the
   whole run is **extrapolated**: ``load + per_sample * N`` on one core, and
   ``load + per_sample * N / W`` for W cores with perfect scaling (the generous
   comparison, reported as the headline ratio).

``--trajdata`` runs the trajdata case instead (``benchmarks/convert_trajdata.py``): trajbench against
trajdata 1.4.0, run from its own venv, on a realistic v1.0-mini dataroot; writes
``benchmarks/results/convert-trajdata.json``.

Writes ``benchmarks/results/convert-<density>-<scenes>.json`` (with the load average
at the start and end of the whole run) and prints a summary.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parent / "results" / "convert.json"
REPO = Path(__file__).resolve().parent.parent
SPLITS = ("train", "train_val", "val")
REFERENCE_RADIUS_M = 80.0
LANE_RESOLUTION_M = 1.0


# --------------------------------------------------------------------------- memory


def _children(pid: int) -> list[int]:
    found: list[int] = []
    try:
        for task in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{task}/children") as handle:
                found.extend(int(c) for c in handle.read().split())
    except OSError:
        pass
    return found


def tree_pss_mb(pid: int) -> float:
    """Summed proportional set size of ``pid`` and all its descendants (MB)."""
    total_kb, stack = 0, [pid]
    while stack:
        current = stack.pop()
        stack.extend(_children(current))
        try:
            with open(f"/proc/{current}/smaps_rollup") as handle:
                for line in handle:
                    if line.startswith("Pss:"):
                        total_kb += int(line.split()[1])
                        break
        except OSError:
            continue
    return total_kb / 1024


def nuscenes_convert_command(dataroot: Path, version: str, out: Path, workers: int) -> list[str]:
    """``trajbench convert`` of every split of a nuScenes-format dataroot, as this tree's
    Python runs it (the command each nuScenes case times)."""
    return [
        sys.executable, "-m", "trajbench", "convert", str(dataroot), "--version", version,
        "--split", "all", "--out", str(out), "--workers", str(workers), "--no-progress",
    ]  # fmt: skip


def run_measured(
    command: list[str], env: Mapping[str, str] | None = None, cwd: Path = REPO
) -> dict[str, Any]:
    """Run ``command`` in ``cwd`` (``python -m`` imports from there first) and ``env``
    (default this one's); wall time, CPU time, its output, the peak summed PSS of its
    process tree."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    load_before = os.getloadavg()[0]
    start = time.perf_counter()
    process = subprocess.Popen(
        command,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=cwd,
        env=None if env is None else dict(env),
    )
    peak = [0.0]

    def sample() -> None:
        while process.poll() is None:
            peak[0] = max(peak[0], tree_pss_mb(process.pid))
            time.sleep(0.1)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    stdout, stderr = process.communicate()
    wall = time.perf_counter() - start
    sampler.join()
    if process.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed ({process.returncode}):\n{stderr[-4000:]}")
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "stdout": stdout,
        "peak_tree_pss_mb": peak[0],
        "load_average": [load_before, os.getloadavg()[0]],
    }


def children_max_rss_mb() -> float:
    """Largest RSS of any finished child process so far (Linux reports KB)."""
    return resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024


# --------------------------------------------------------------------------- dataroot


def ensure_dataroot(
    work: Path, scenes: int, seed: int, density: str = "realistic"
) -> tuple[Path, dict[str, Any], float | None]:
    """The synthetic dataroot of (scenes, seed, density) under ``work``, generated if missing."""
    root = work / f"synthetic-{density}-{scenes}-seed{seed}"
    marker = root / "SYNTHETIC.json"
    if marker.is_file() and (root / "SYNTHETIC_STATS.json").is_file():
        summary = json.loads(marker.read_text())
        if (
            summary.get("scenes") == scenes
            and summary.get("seed") == seed
            and summary.get("config", {}).get("density", "light") == density
        ):
            return root, summary, None
    if root.exists():
        shutil.rmtree(root)
    from trajbench.converters.synthetic import density_config, write_dataroot

    start = time.perf_counter()
    write_dataroot(root, density_config(density, scenes=scenes, seed=seed))
    return root, json.loads(marker.read_text()), time.perf_counter() - start


# --------------------------------------------------------------------------- reference


def reference_main(dataroot: Path, samples: int) -> None:
    """The devkit path (run as a subprocess); prints one JSON line of timings."""
    import numpy as np
    from nuscenes import NuScenes
    from nuscenes.eval.prediction.splits import get_prediction_challenge_split
    from nuscenes.map_expansion.map_api import NuScenesMap
    from nuscenes.prediction import PredictHelper
    from nuscenes.prediction.helper import convert_global_coords_to_local

    start, cpu_start = time.perf_counter(), time.process_time()
    nusc = NuScenes("v1.0-trainval", dataroot=str(dataroot), verbose=False)
    helper = PredictHelper(nusc)
    maps = {
        location: NuScenesMap(dataroot=str(dataroot), map_name=location)
        for location in sorted({log["location"] for log in nusc.log})
    }
    entries = [
        e for split in SPLITS for e in get_prediction_challenge_split(split, dataroot=str(dataroot))
    ]
    load_s, load_cpu_s = time.perf_counter() - start, time.process_time() - cpu_start

    chosen = [entries[int(i)] for i in np.linspace(0, len(entries) - 1, min(samples, len(entries)))]
    lane_points = 0
    start, cpu_start = time.perf_counter(), time.process_time()
    for entry in chosen:
        instance, sample = entry.split("_")
        helper.get_past_for_agent(instance, sample, seconds=2, in_agent_frame=True)
        helper.get_future_for_agent(instance, sample, seconds=6, in_agent_frame=True)
        helper.get_past_for_sample(sample, seconds=2, in_agent_frame=False)
        annotation = helper.get_sample_annotation(instance, sample)
        x, y = annotation["translation"][:2]
        nmap = maps[helper.get_map_name_from_sample_token(sample)]
        records = nmap.get_records_in_radius(x, y, REFERENCE_RADIUS_M, ["lane", "lane_connector"])
        tokens = records["lane"] + records["lane_connector"]
        for poses in nmap.discretize_lanes(tokens, LANE_RESOLUTION_M).values():
            if poses:
                local = convert_global_coords_to_local(
                    np.asarray(poses)[:, :2], annotation["translation"], annotation["rotation"]
                )
                lane_points += len(local)
    per_sample_s = (time.perf_counter() - start) / max(len(chosen), 1)
    per_sample_cpu_s = (time.process_time() - cpu_start) / max(len(chosen), 1)
    print(
        json.dumps(
            {
                "load_s": load_s,
                "per_sample_s": per_sample_s,
                "load_cpu_s": load_cpu_s,
                "per_sample_cpu_s": per_sample_cpu_s,
                "timed_samples": len(chosen),
                "total_samples": len(entries),
                "lane_points": lane_points,
                "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            }
        )
    )


# --------------------------------------------------------------------------- main


def main() -> None:
    from convert_trajdata import add_trajdata_arguments, run_trajdata_entries

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenes", type=int, default=850)
    parser.add_argument("--density", default="realistic", help="light | realistic")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--reference-samples", type=int, default=400)
    parser.add_argument("--work", type=Path, default=Path("/tmp/trajbench-bench-convert"))
    parser.add_argument(
        "--results",
        type=Path,
        default=None,
        help="default: results/convert-<density>-<scenes>.json",
    )
    parser.add_argument("--_reference", type=Path, default=None, help=argparse.SUPPRESS)
    parser.add_argument(
        "--case",
        default="nuscenes",
        choices=("nuscenes", "av2", "versions"),
        help="nuscenes: against the devkit path | av2: against av2's bare load "
        "(benchmarks/convert_av2.py) | versions: --before checkout against this one "
        "(benchmarks/convert_versions.py)",
    )
    parser.add_argument("--av2-scenarios", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--before", type=Path, default=None, help="versions, av2: the old checkout")
    add_trajdata_arguments(parser)  # the trajdata case: benchmarks/convert_trajdata.py
    args = parser.parse_args()
    if run_trajdata_entries(args):
        return
    if args._reference is not None:
        reference_main(args._reference, args.reference_samples)
        return
    if args.case == "av2":
        from convert_av2 import av2_case

        default = RESULTS.with_name("convert-av2.json")
        av2_case(
            args.work, args.av2_scenarios, args.repeats, args.seed, args.results or default,
            before=args.before,
        )  # fmt: skip
        return
    if args.case == "versions":
        from convert_versions import versions_case

        if args.before is None:
            raise SystemExit("--case versions needs --before CHECKOUT")
        default = RESULTS.with_name(f"convert-{args.density}-{args.scenes}-schema2.json")
        versions_case(
            args.work, args.before, args.scenes, args.seed, args.density, args.workers,
            args.repeats, args.results or default,
        )  # fmt: skip
        return

    if args.results is None:
        args.results = RESULTS.with_name(f"convert-{args.density}-{args.scenes}.json")
    run_load_start = os.getloadavg()
    args.work.mkdir(parents=True, exist_ok=True)
    dataroot, summary, synth_s = ensure_dataroot(args.work, args.scenes, args.seed, args.density)
    stats_file = dataroot / "SYNTHETIC_STATS.json"
    stats = json.loads(stats_file.read_text()) if stats_file.is_file() else None
    expected = sum(summary["prediction_entries"][s] for s in SPLITS)
    print(
        f"dataroot {dataroot}: {summary['scenes']} scenes, {summary['samples']} keyframes, "
        f"{summary['annotations']} annotations, {expected} prediction samples"
        + (f" (generated in {synth_s:.0f} s)" if synth_s else " (reused)"),
        flush=True,
    )

    out = args.work / f"shards-{args.density}-{args.scenes}"
    if out.exists():
        shutil.rmtree(out)
    ours = run_measured(nuscenes_convert_command(dataroot, "v1.0-trainval", out, args.workers))
    ours_rss = children_max_rss_mb()
    counts = json.loads(ours["stdout"])["splits"]
    converted = sum(v["samples"] for v in counts.values())
    if converted != expected:
        raise SystemExit(f"converted {converted} samples, the split file lists {expected}")
    ours_rate = converted / ours["wall_s"]
    ours_cpu_rate = converted / ours["cpu_s"]  # samples per CPU-second, all processes together
    print(
        f"trajbench: {converted} samples in {ours['wall_s']:.1f} s wall = {ours_rate:.0f} samples/s "
        f"({args.workers} workers; {ours['cpu_s']:.1f} CPU-s = {ours_cpu_rate:.0f} samples per CPU-s), "
        f"peak RSS {ours_rss:.0f} MB, peak tree PSS {ours['peak_tree_pss_mb']:.0f} MB, "
        f"load average {ours['load_average'][0]:.1f} -> {ours['load_average'][1]:.1f}",
        flush=True,
    )

    reference = run_measured(
        [
            sys.executable,
            str(Path(__file__).resolve()),
            "--_reference",
            str(dataroot),
            "--reference-samples",
            str(args.reference_samples),
        ]
    )
    ref = json.loads(reference["stdout"].strip().splitlines()[-1])
    total = ref["total_samples"]
    w = args.workers
    one_core_s = ref["load_s"] + ref["per_sample_s"] * total
    w_core_s = ref["load_s"] + ref["per_sample_s"] * total / w
    ref_rate_1, ref_rate_w = total / one_core_s, total / w_core_s
    ref_cpu_s = ref["load_cpu_s"] + ref["per_sample_cpu_s"] * total
    ref_cpu_rate = total / ref_cpu_s
    print(
        f"devkit: load {ref['load_s']:.1f} s, {1000 * ref['per_sample_s']:.1f} ms/sample wall "
        f"({1000 * ref['per_sample_cpu_s']:.1f} ms CPU) over {ref['timed_samples']} samples; EXTRAPOLATED to "
        f"{total} samples: {one_core_s:.0f} s on 1 core ({ref_rate_1:.1f} samples/s), {w_core_s:.0f} s on {w} "
        f"cores with perfect scaling ({ref_rate_w:.1f} samples/s), {ref_cpu_s:.0f} CPU-s "
        f"({ref_cpu_rate:.1f} samples per CPU-s); peak RSS {ref['max_rss_mb']:.0f} MB",
        flush=True,
    )
    print(
        f"ratio (wall): {ours_rate / ref_rate_w:.0f}x vs the devkit on {w} cores (perfect scaling), "
        f"{ours_rate / ref_rate_1:.0f}x vs one core; ratio (CPU time): {ours_cpu_rate / ref_cpu_rate:.0f}x",
        flush=True,
    )

    result = {
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "note": "wall times depend on other load on the machine (load_average); CPU times do not",
        },
        "dataroot": {
            "scenes": summary["scenes"],
            "seed": args.seed,
            "keyframes": summary["samples"],
            "annotations": summary["annotations"],
            "instances": summary["instances"],
            "locations": summary["locations"],
            "prediction_samples": expected,
            "generated_s": synth_s,
            "density": args.density,
            "statistics": stats,
        },
        "load_average_run": {"start": run_load_start, "end": os.getloadavg()},
        "trajbench": {
            "samples": converted,
            "splits": counts,
            "workers": w,
            "wall_s": ours["wall_s"],
            "samples_per_s": ours_rate,
            "cpu_s": ours["cpu_s"],
            "samples_per_cpu_s": ours_cpu_rate,
            "peak_rss_mb": ours_rss,
            "peak_tree_pss_mb": ours["peak_tree_pss_mb"],
            "load_average": ours["load_average"],
        },
        "devkit_reference": {
            "method": "NuScenes + PredictHelper past/future/get_past_for_sample + NuScenesMap."
            f"get_records_in_radius({REFERENCE_RADIUS_M:.0f} m) + discretize_lanes({LANE_RESOLUTION_M} m)",
            "extrapolated": f"timed on {ref['timed_samples']} of {total} samples; totals = load + per_sample * N",
            "load_s": ref["load_s"],
            "per_sample_s": ref["per_sample_s"],
            "load_cpu_s": ref["load_cpu_s"],
            "per_sample_cpu_s": ref["per_sample_cpu_s"],
            "timed_samples": ref["timed_samples"],
            "total_samples": total,
            "one_core_s": one_core_s,
            "one_core_samples_per_s": ref_rate_1,
            f"{w}_core_perfect_scaling_s": w_core_s,
            f"{w}_core_perfect_scaling_samples_per_s": ref_rate_w,
            "cpu_s": ref_cpu_s,
            "samples_per_cpu_s": ref_cpu_rate,
            "peak_rss_mb": ref["max_rss_mb"],
            "load_average": reference["load_average"],
        },
        "ratio_wall_vs_devkit_same_cores": ours_rate / ref_rate_w,
        "ratio_wall_vs_devkit_one_core": ours_rate / ref_rate_1,
        "ratio_cpu_time": ours_cpu_rate / ref_cpu_rate,
    }
    args.results.parent.mkdir(parents=True, exist_ok=True)
    args.results.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.results}")


if __name__ == "__main__":
    main()
