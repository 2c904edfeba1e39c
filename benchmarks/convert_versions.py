"""The before / after case of ``benchmarks/convert.py``: the nuScenes conversion of two
checkouts of trajbench on the same realistic-density dataroot, interleaved in one run.

    python benchmarks/convert.py --case versions --before /path/to/old/checkout --scenes 30

Each repeat runs ``python -m trajbench convert DATAROOT --split all --workers W`` with
``PYTHONPATH`` set to the ``--before`` checkout, then to this one (a fresh output folder
each; a run whose ``trajbench`` or nuScenes converter package imports from outside its
checkout is refused), and records wall time, CPU time and the peak summed PSS of the
process tree (as the nuScenes case does). The two outputs are then compared column by
column (``scripts/compare_shards.py``: every shard column, the maps). Writes
``benchmarks/results/convert-<density>-<scenes>-schema2.json`` with the load average of
every run and the commit of each checkout.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from convert import (  # benchmarks/ is the script's folder
    REPO,
    ensure_dataroot,
    nuscenes_convert_command,
    run_measured,
)

# where a checkout's trajbench and nuScenes converter import from: the converters are
# trajbench.converters where the checkout has trajbench/converters, else the top-level
# package ``converters`` of older checkouts (whose trajbench.converters, if imported,
# would come from the editable install's tree instead)
_WHERE_IMPORTED = """
import importlib, json, os, trajbench
inside = os.path.isdir(os.path.join(os.path.dirname(trajbench.__file__), "converters"))
converter = importlib.import_module(
    "trajbench.converters.nuscenes" if inside else "converters.nuscenes"
)
print(json.dumps({"trajbench": trajbench.__file__, "converter": converter.__file__}))
"""


def _commit(checkout: Path) -> str:
    done = subprocess.run(
        ["git", "-C", str(checkout), "rev-parse", "--short", "HEAD"],
        capture_output=True,
        text=True,
        check=False,
    )
    return done.stdout.strip() or "unknown"


def _convert(checkout: Path, dataroot: Path, out: Path, workers: int) -> dict[str, Any]:
    if out.exists():
        shutil.rmtree(out)
    command = nuscenes_convert_command(dataroot, "v1.0-trainval", out, workers)
    environment = {**os.environ, "PYTHONPATH": str(checkout)}
    run = run_measured(command, env=environment, cwd=checkout)
    imported = json.loads(
        subprocess.run(
            [sys.executable, "-c", _WHERE_IMPORTED], env=environment, cwd=checkout,
            capture_output=True, text=True, check=True,
        ).stdout
    )  # fmt: skip
    run["trajbench_imported_from"] = imported["trajbench"]
    run["nuscenes_converter_imported_from"] = imported["converter"]
    for package, where in imported.items():
        if not where.startswith(str(checkout)):
            raise SystemExit(f"{checkout}: the {package} package imports from {where}")
    splits = json.loads(run.pop("stdout"))["splits"]
    run["samples"] = sum(v["samples"] for v in splits.values())
    return run


def versions_case(
    work: Path,
    before: Path,
    scenes: int,
    seed: int,
    density: str,
    workers: int,
    repeats: int,
    results: Path,
) -> None:
    """Module docstring."""
    work.mkdir(parents=True, exist_ok=True)
    load_start = os.getloadavg()
    dataroot, summary, _ = ensure_dataroot(work, scenes, seed, density)
    sides: dict[str, list[dict[str, Any]]] = {"before": [], "after": []}
    for repeat in range(repeats):
        for side, checkout in (("before", before), ("after", REPO)):
            run = _convert(checkout, dataroot, work / f"shards-{side}", workers)
            sides[side].append(run)
            print(
                f"repeat {repeat} {side}: {run['samples']} samples, {run['wall_s']:.1f} s wall, "
                f"{run['cpu_s']:.1f} CPU-s, peak PSS {run['peak_tree_pss_mb']:.0f} MB, load "
                f"{run['load_average'][0]:.1f} -> {run['load_average'][1]:.1f}",
                flush=True,
            )
    spec = importlib.util.spec_from_file_location(
        "compare_shards", REPO / "scripts" / "compare_shards.py"
    )
    assert spec is not None and spec.loader is not None
    compare_shards = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(compare_shards)
    comparison = compare_shards.compare(work / "shards-before", work / "shards-after", set())
    best = {side: min(runs, key=lambda run: run["cpu_s"]) for side, runs in sides.items()}
    result = {
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": {"cpus": os.cpu_count(), "note": "shared by several agents (load_average)"},
        "load_average_run": {"start": load_start, "end": os.getloadavg()},
        "dataroot": {
            "scenes": scenes,
            "density": density,
            "seed": seed,
            "keyframes": summary["samples"],
            "annotations": summary["annotations"],
        },
        "workers": workers,
        "before": {"checkout": str(before), "commit": _commit(before), "runs": sides["before"]},
        "after": {"checkout": str(REPO), "commit": _commit(REPO), "runs": sides["after"]},
        "best_cpu_s": {side: run["cpu_s"] for side, run in best.items()},
        "best_wall_s": {side: min(r["wall_s"] for r in runs) for side, runs in sides.items()},
        "ratio_cpu_after_over_before": best["after"]["cpu_s"] / best["before"]["cpu_s"],
        "ratio_wall_after_over_before": min(r["wall_s"] for r in sides["after"])
        / min(r["wall_s"] for r in sides["before"]),
        "shard_columns": {
            "shards": comparison["shards"],
            "rows": comparison["rows"],
            "columns_differing": comparison["columns_differing"],
            "columns_missing": comparison["columns_missing"],
            "maps_differing": comparison["maps_differing"],
            "file_metadata_equal": comparison["file_metadata_equal"],
        },
    }
    results.parent.mkdir(parents=True, exist_ok=True)
    results.write_text(json.dumps(result, indent=2) + "\n")
    print(
        f"after / before: CPU {result['ratio_cpu_after_over_before']:.2f}, wall "
        f"{result['ratio_wall_after_over_before']:.2f} (best of {repeats}); columns differing: "
        f"{comparison['columns_differing'] or 'none'}; wrote {results}",
        flush=True,
    )
