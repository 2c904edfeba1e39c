"""Does the synthetic world move like the real one? Motion statistics, synthetic against real.

    python benchmarks/motion_stats.py                  # default `trajbench synth` dataroot, seed 0
    python benchmarks/motion_stats.py --seeds 0 1 2 3  # several default dataroots, one row each
    python benchmarks/motion_stats.py --write-real     # also rewrite the committed real figures

Both sides go through the same code (:func:`converters.synthetic.motion.shard_motion_stats`
on converted shards): the eight real nuScenes-mini scenes in ``../shared/data``
(ScenarioNet pickles, converted as ``trajbench convert --source scenarionet``) and a
default ``trajbench synth`` dataroot (6 scenes, light density, converted as
``trajbench convert``). Prints every compared figure (mean, 10th and 90th percentiles of
each distribution, the fractions) with the relative difference (synthetic - real) /
|real|; the goal is |difference| <= 20 % everywhere. Writes
``benchmarks/results/motion-stats.json``; ``--write-real`` also writes
``converters/synthetic/real_motion_stats.json`` (what ``trajbench synth`` and the tests
compare with).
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

from converters.common import ConvertConfig
from converters.scenarionet import convert_scenarionet
from converters.synthetic import SynthConfig, write_dataroot
from converters.synthetic.motion import (
    REAL_MOTION_FILE,
    REL_TOLERANCE,
    compare_motion,
    dataroot_motion_stats,
    shard_motion_stats,
)

ROOT = Path(__file__).resolve().parents[1]
REAL_SCENES = ROOT.parent / "shared" / "data" / "scenarionet-nuscenes-mini"
RESULT = ROOT / "benchmarks" / "results" / "motion-stats.json"


def _commit() -> str:
    out = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    )
    return out.stdout.strip() or "unknown"


def real_stats(scenes: Path, work: Path) -> dict[str, Any]:
    """Motion statistics of the real ScenarioNet scenes (every scene, one split)."""
    out = work / "real"
    convert_scenarionet(scenes, out, ConvertConfig(), progress=False)
    return shard_motion_stats(out)


def synthetic_stats(seed: int, work: Path) -> dict[str, Any]:
    """Motion statistics of a default ``trajbench synth`` dataroot of ``seed``."""
    config = SynthConfig(seed=seed)
    root = write_dataroot(work / f"synth-{seed}", config)
    return dataroot_motion_stats(root, config.version)


def _table(rows: list[dict[str, Any]], label: str) -> str:
    lines = [
        f"| group | statistic | key | {label} | real | difference |",
        "|---|---|---|---:|---:|---:|",
    ]
    for r in rows:
        mark = "" if r["within"] else " **x**"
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
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="motion-stats-") as tmp:
        work = Path(tmp)
        real = real_stats(args.real, work)
        synthetic = {seed: synthetic_stats(seed, work) for seed in args.seeds}
    result: dict[str, Any] = {
        "what": "motion statistics of converted shards, default `trajbench synth` dataroots "
        "against the 8 real nuScenes-mini scenes (converters.synthetic.motion)",
        "command": "python benchmarks/motion_stats.py --seeds "
        + " ".join(str(s) for s in args.seeds),
        "date": datetime.date.today().isoformat(),
        "commit": _commit(),
        "platform": platform.platform(),
        "tolerance": REL_TOLERANCE,
        "real": real,
        "synthetic": {},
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
