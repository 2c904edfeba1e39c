"""Does the synthetic world move like the real one? Motion statistics, synthetic against real.

    python benchmarks/motion_stats.py                  # default `trajbench synth` dataroot, seed 0
    python benchmarks/motion_stats.py --seeds 0 1 2 3  # several default dataroots, one row each
    python benchmarks/motion_stats.py --write-real     # also rewrite the committed real figures

With several seeds it also prints the seeds pooled (every dataroot's samples together:
what the generator gives on average) and each figure's spread over the seeds (smallest
and largest relative difference). ``--bootstrap N`` resamples the real scenes N times
(8 of the 8, with replacement, generator seed 0) and prints the 10th and 90th
percentiles of the resampled figures' relative difference from the real ones: how much
the real figures themselves move with the choice of scenes.

Both sides go through the same code (:func:`trajbench.converters.synthetic.motion.motion_of_rows`
of the converted shards' :func:`~trajbench.converters.synthetic.motion.shard_rows`): the eight real nuScenes-mini scenes in ``../shared/data``
(ScenarioNet pickles, converted as ``trajbench convert --source scenarionet``) and a
default ``trajbench synth`` dataroot (6 scenes, light density, converted as
``trajbench convert``). Prints every compared figure (mean, 10th and 90th percentiles of
each distribution, the fractions) with the relative difference (synthetic - real) /
|real|; the goal is |difference| <= 20 % everywhere. Writes
``benchmarks/results/motion-stats.json``; ``--write-real`` also writes
``converters/synthetic/real_motion_stats.json`` (what ``trajbench synth`` and the tests
compare with). It also prints the quantiles of the moving vehicles' distance to the ego
(real pickles against the synthetic JSON tables), which the synthetic vehicles' sensing
radius is set against.
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from motion_diagnostics import diagnostics, diagnostics_table  # benchmarks/, beside this file

from trajbench.converters.common import ConvertConfig
from trajbench.converters.scenarionet import convert_scenarionet
from trajbench.converters.scenarionet.scenario import parse_scenario
from trajbench.converters.scenarionet.unpickler import load_pickle
from trajbench.converters.synthetic import SynthConfig, write_dataroot
from trajbench.converters.synthetic.motion import (
    REAL_MOTION_FILE,
    REL_TOLERANCE,
    compare_motion,
    dataroot_rows,
    motion_of_rows,
    shard_rows,
)
from trajbench.core.errors import DataError

ROOT = Path(__file__).resolve().parents[1]
REAL_SCENES = ROOT.parent / "shared" / "data" / "scenarionet-nuscenes-mini"
RESULT = ROOT / "benchmarks" / "results" / "motion-stats.json"


def _commit() -> str:
    out = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    )
    return out.stdout.strip() or "unknown"


Rows = list[dict[str, Any]]


def real_rows(scenes: Path, work: Path) -> Rows:
    """Shard rows of the real ScenarioNet scenes (every scene, one split)."""
    out = work / "real"
    convert_scenarionet(scenes, out, ConvertConfig(), progress=False)
    return list(shard_rows(out))


def synthetic_rows(seed: int, work: Path) -> tuple[Rows, np.ndarray]:
    """Shard rows of a default ``trajbench synth`` dataroot of ``seed`` (scene names and
    sample ids prefixed by the seed, so that seeds pool without collisions), and its
    :func:`synthetic_ego_distances`."""
    config = SynthConfig(seed=seed)
    root = write_dataroot(work / f"synth-{seed}", config)
    rows = dataroot_rows(root, config.version, prefix=f"{seed}/")
    return rows, synthetic_ego_distances(root, config.version)


MOVING_VEHICLE_MPS = 2.0  # a vehicle track whose median 2 Hz chord speed is above this moves


def _moving_distances(tracks: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Distances to the ego of every annotation of the moving tracks among ``tracks``
    ((n, 2) positions on the 2 Hz grid, (n, 2) ego positions at the same keyframes)."""
    out = []
    for xy, ego in tracks:
        if len(xy) < 2:
            continue
        if np.median(np.linalg.norm(np.diff(xy, axis=0), axis=1)) / 0.5 > MOVING_VEHICLE_MPS:
            out.append(np.linalg.norm(xy - ego, axis=1))
    return np.concatenate(out) if out else np.zeros(0)


def real_ego_distances(scenes: Path) -> np.ndarray:
    """Ego distances of the moving vehicles' annotations of the real ScenarioNet scenes
    (every fifth 10 Hz state: the keyframes)."""
    tracks = []
    for path in sorted(scenes.glob("*.pkl")):
        scenario = parse_scenario(load_pickle(path), path.name, str(path))
        assert scenario.sdc_id is not None, path
        ego = scenario.tracks[scenario.sdc_id].position[::5]
        for name, track in scenario.tracks.items():
            if track.agent_type != "vehicle" or name == scenario.sdc_id:
                continue
            valid = track.valid[::5]
            tracks.append((track.position[::5][valid], ego[valid]))
    return _moving_distances(tracks)


def synthetic_ego_distances(root: Path, version: str) -> np.ndarray:
    """The same for a synthetic dataroot's vehicle instances (JSON tables)."""
    table = {n: json.loads((root / version / f"{n}.json").read_text()) for n in _TABLES}
    ego_pose = {r["token"]: r["translation"][:2] for r in table["ego_pose"]}
    ego_of_sample = {r["sample_token"]: ego_pose[r["ego_pose_token"]] for r in table["sample_data"]}
    vehicle = {r["token"] for r in table["category"] if r["name"].startswith("vehicle.")}
    annotations = {r["token"]: r for r in table["sample_annotation"]}
    tracks = []
    for instance in table["instance"]:
        if instance["category_token"] not in vehicle:
            continue
        chain, token = [], instance["first_annotation_token"]
        while token:
            chain.append(annotations[token])
            token = annotations[token]["next"]
        xy = np.array([a["translation"][:2] for a in chain])
        ego = np.array([ego_of_sample[a["sample_token"]] for a in chain])
        tracks.append((xy, ego))
    return _moving_distances(tracks)


_TABLES = ("ego_pose", "sample_data", "category", "sample_annotation", "instance")
DISTANCE_QUANTILES = (50, 90, 99, 100)


def scene_bootstrap(rows: Rows, resamples: int) -> tuple[list[dict[str, Any]], list[int]]:
    """Per compared figure: the 10th and 90th percentiles of (resampled - real) / |real|
    over ``resamples`` draws of as many scenes as there are, with replacement (seed 0);
    and per draw, how many figures are within REL_TOLERANCE of the real ones (how often
    the real scenes themselves pass the synthetic dataroot's test)."""
    scenes = sorted({r["scene_name"] for r in rows})
    by_scene = {name: [r for r in rows if r["scene_name"] == name] for name in scenes}
    real = motion_of_rows(rows)
    rng = np.random.default_rng(0)
    draws = []
    within = []
    for _ in range(resamples):
        picked: Rows = []
        for k, i in enumerate(rng.integers(len(scenes), size=len(scenes))):
            picked += [
                {**r, "scene_name": f"{k}/{r['scene_name']}", "sample_id": f"{k}/{r['sample_id']}"}
                for r in by_scene[scenes[int(i)]]
            ]
        comparison = compare_motion(motion_of_rows(picked), real)
        draws.append([c["relative_difference"] for c in comparison])
        within.append(sum(c["within"] for c in comparison))
    spread = np.array(draws)
    out = []
    for j, row in enumerate(compare_motion(real, real)):
        finite = spread[:, j][np.isfinite(spread[:, j])]
        out.append(
            {
                "group": row["group"],
                "statistic": row["statistic"],
                "key": row["key"],
                "p10": float(np.percentile(finite, 10)),
                "p90": float(np.percentile(finite, 90)),
            }
        )
    return out, within


def _table(rows: list[dict[str, Any]], label: str) -> str:
    lines = [
        f"| group | statistic | key | {label} | real | difference |",
        "|---|---|---|---:|---:|---:|",
    ]
    for r in rows:
        mark = (
            ""
            if r["within"]
            else " (within the mm resolution)"
            if r["within_resolution"]
            else " **x**"
        )
        lines.append(
            f"| {r['group']} | {r['statistic']} | {r['key']} | {r['synthetic']:.4g} | "
            f"{r['real']:.4g} | {100 * r['relative_difference']:+.0f} %{mark} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--real", type=Path, default=REAL_SCENES)
    parser.add_argument("--write-real", action="store_true")
    parser.add_argument("--out", type=Path, default=RESULT)
    parser.add_argument("--bootstrap", type=int, default=0, metavar="N")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="motion-stats-") as tmp:
        work = Path(tmp)
        real_scene_rows = real_rows(args.real, work)
        real = motion_of_rows(real_scene_rows)
        seed_rows: dict[int, Rows] = {}
        seed_distances: dict[int, np.ndarray] = {}
        refused: dict[str, str] = {}
        for seed in args.seeds:
            try:
                seed_rows[seed], seed_distances[seed] = synthetic_rows(seed, work)
            except DataError as error:  # e.g. a prediction split without entries
                refused[str(seed)] = str(error)
                print(f"seed {seed}: the dataroot does not convert ({error}); left out")
    synthetic = {seed: motion_of_rows(r) for seed, r in seed_rows.items()}
    result: dict[str, Any] = {
        "what": "motion statistics of converted shards, default `trajbench synth` dataroots "
        "against the 8 real nuScenes-mini scenes (trajbench.converters.synthetic.motion)",
        "command": "python benchmarks/motion_stats.py --seeds "
        + " ".join(str(s) for s in args.seeds)
        + (f" --bootstrap {args.bootstrap}" if args.bootstrap else ""),
        "date": datetime.date.today().isoformat(),
        "commit": _commit(),
        "platform": platform.platform(),
        "tolerance": REL_TOLERANCE,
        "real": real,
        "synthetic": {},
        "not_converted": refused,
    }
    for seed, stats in synthetic.items():
        rows = compare_motion(stats, real)
        within = sum(r["within"] for r in rows)
        result["synthetic"][str(seed)] = {
            "stats": stats,
            "comparison": rows,
            "within": within,
            "compared": len(rows),
        }
        print(f"\nseed {seed}: {within} of {len(rows)} figures within {REL_TOLERANCE:.0%}")
        print(_table(rows, f"synthetic (seed {seed})"))
    if len(seed_rows) > 1:
        pooled_stats = motion_of_rows([r for rs in seed_rows.values() for r in rs])
        pooled = compare_motion(pooled_stats, real)
        per_seed = [result["synthetic"][str(seed)]["comparison"] for seed in seed_rows]
        for j, row in enumerate(pooled):
            diffs = [rows_[j]["relative_difference"] for rows_ in per_seed]
            row["seed_min"], row["seed_max"] = min(diffs), max(diffs)
            row["seeds_within"] = sum(rows_[j]["within"] for rows_ in per_seed)
        within = sum(r["within"] for r in pooled)
        result["pooled"] = {"stats": pooled_stats, "comparison": pooled, "within": within}
        print(f"\nseeds {list(seed_rows)} pooled: {within} of {len(pooled)} figures within")
        print(
            "| group | statistic | key | pooled | real | difference | seed spread | seeds within |"
        )
        print("|---|---|---|---:|---:|---:|---:|---:|")
        for r in pooled:
            print(
                f"| {r['group']} | {r['statistic']} | {r['key']} | {r['synthetic']:.4g} | "
                f"{r['real']:.4g} | {100 * r['relative_difference']:+.0f} % | "
                f"{100 * r['seed_min']:+.0f} to {100 * r['seed_max']:+.0f} % | "
                f"{r['seeds_within']} of {len(seed_rows)} |"
            )
    if args.bootstrap:
        boot, within_per_draw = scene_bootstrap(real_scene_rows, args.bootstrap)
        result["real_scene_bootstrap"] = {
            "resamples": args.bootstrap,
            "figures": boot,
            "within_per_draw": within_per_draw,
        }
        print(
            f"\nreal scenes resampled: figures within {REL_TOLERANCE:.0%} of the real ones per "
            f"draw: mean {np.mean(within_per_draw):.1f}, {min(within_per_draw)} to "
            f"{max(within_per_draw)}, all of them in {sum(w == len(boot) for w in within_per_draw)} "
            f"of {args.bootstrap} draws"
        )
        print(f"\nreal scenes resampled {args.bootstrap} times: 10th-90th percentile of the change")
        for b in boot:
            print(
                f"| {b['group']} | {b['statistic']} | {b['key']} | "
                f"{100 * b['p10']:+.0f} to {100 * b['p90']:+.0f} % |"
            )
    if seed_rows:
        pooled_rows = [r for rs in seed_rows.values() for r in rs]
        result["diagnostics"] = {
            "what": "where the motion differs (benchmarks/motion_diagnostics.py): the "
            "all-agent figures by agent type, what fast targets do in the next 6 s, and "
            "vehicles' yaw rate by speed; synthetic = every seed pooled",
            "real": diagnostics(real_scene_rows),
            "synthetic_pooled": diagnostics(pooled_rows),
        }
        print("\nwhere the motion differs (real against the seeds pooled):")
        print(
            diagnostics_table(
                result["diagnostics"]["real"], result["diagnostics"]["synthetic_pooled"]
            )
        )
    real_d = real_ego_distances(args.real)
    synth_d = np.concatenate(list(seed_distances.values()))
    result["moving_vehicle_ego_distance_m"] = {
        "what": "distance from the ego of every annotation of a moving vehicle (median "
        f"chord speed > {MOVING_VEHICLE_MPS} m/s), quantiles {list(DISTANCE_QUANTILES)}: "
        "what the sensing radius of the synthetic vehicles is set against",
        "real": np.percentile(real_d, DISTANCE_QUANTILES).round(1).tolist(),
        "synthetic_pooled": np.percentile(synth_d, DISTANCE_QUANTILES).round(1).tolist(),
    }
    print(f"\nmoving vehicles' distance to the ego, quantiles {list(DISTANCE_QUANTILES)} (m):")
    print(f"| real | {result['moving_vehicle_ego_distance_m']['real']} |")
    print(f"| synthetic (pooled) | {result['moving_vehicle_ego_distance_m']['synthetic_pooled']} |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"\nwrote {args.out}")
    if args.write_real:
        REAL_MOTION_FILE.write_text(
            json.dumps(
                {
                    "source": "real nuScenes v1.0-mini via ScenarioNet (8 mini_train scenes, "
                    "../shared/data/scenarionet-nuscenes-mini), converted with default "
                    "options; written by benchmarks/motion_stats.py --write-real",
                    "date": result["date"],
                    "motion": real,
                },
                indent=1,
            )
            + "\n"
        )
        print(f"wrote {REAL_MOTION_FILE}")


if __name__ == "__main__":
    main()
