"""Copy the best checkpoint of finished runs, with what ``trajbench evaluate`` reads, into
``leaderboards/checkpoints/fold-<f>/<name>/``.

    python leaderboards/checkpoints/publish.py --sweep results/scene-folds

For every fold folder ``SWEEP/folds/fold-<f>/runs/<settings>/`` and every run key of
``RUN_KEYS`` (prefix match), the run's ``config.json``, ``env.json``, ``DONE`` and
``checkpoints/best.pt`` are copied; nothing else (not ``last.pt``, whose optimiser state
triples the size, nor the predictions, which ``evaluate`` writes again).

Two records are translated to what the code reads today, and each translation is
listed in the folder's ``published.json`` (with the source run, its commit and the
SHA-256 of the original checkpoint):

- Runs trained while ``TrajLLMConfig`` had a ``normalised_decoder`` switch store it
  (``True`` in every published run) in the checkpoint's ``model_config`` and in
  config.json's ``model.config``. The decoder is always the normalised one now and the
  field is gone, so a stored ``True`` is dropped (the same model); ``False`` is refused.
- Runs trained on schema-1.0 shards record ``schema_version`` 1.0 in config.json's
  ``data.manifest``. A 1.0 folder is read on the nuScenes grid (0.5 s, 5 + 12 steps);
  schema 2.0 holds the same rows and adds that grid to the manifest. A 1.0 record on the
  nuScenes grid becomes 2.0 with ``time_grid``, so ``evaluate`` accepts the shards that
  ``convert`` writes today; any other 1.0 record is refused.

The weights, the step and the frozen-weight digest are copied unchanged. The source
folders are only read.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
from pathlib import Path
from typing import Any

import torch

from trajbench.core.errors import DataError
from trajbench.core.io import atomic_write_json
from trajbench.schema import NUSCENES_GRID, SCHEMA_VERSION

# published name -> the run key's prefix inside a fold's settings folder
RUN_KEYS = {
    "trajllm-full": "trajllm-full-k5-f1-s0",
    "lstm_cv-full": "lstm_cv-full-k5-f1-s0",
}
RETIRED_TRUE_FIELDS = ("normalised_decoder",)
COPIED = ("config.json", "env.json", "DONE")
HERE = Path(__file__).resolve().parent


def without_retired(config: dict[str, Any], where: str) -> dict[str, Any]:
    """``config`` less the retired fields, which must be ``True`` (see the module doc)."""
    kept = dict(config)
    for key in RETIRED_TRUE_FIELDS:
        if key in kept and kept.pop(key) is not True:
            raise DataError(f"{where}: {key} is {config[key]!r}; only True is still built")
    return kept


def on_current_schema(manifest: dict[str, Any], where: str) -> tuple[dict[str, Any], list[str]]:
    """A recorded manifest on today's schema (module doc) and the translations made."""
    version = str(manifest.get("schema_version"))
    if version == SCHEMA_VERSION:
        return manifest, []
    grid = NUSCENES_GRID
    steps = (manifest.get("history_steps"), manifest.get("future_steps"))
    if version != "1.0" or steps != (grid.history_steps, grid.future_steps):
        raise DataError(f"{where}: data.manifest schema {version} with steps {steps}")
    translated = {**manifest, "schema_version": SCHEMA_VERSION, "time_grid": grid.to_json()}
    return translated, [
        f"config.json data.manifest.schema_version 1.0 -> {SCHEMA_VERSION}, time_grid "
        f"{grid.to_json()} added (the grid schema 1.0 is read on)"
    ]


def publish_run(run_dir: Path, target: Path) -> None:
    """Copy one run's best checkpoint and records into ``target`` (replaced if present)."""
    tmp = target.with_name(target.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    (tmp / "checkpoints").mkdir(parents=True)
    for name in COPIED:
        shutil.copy2(run_dir / name, tmp / name)
    where = str(run_dir / "config.json")
    record = json.loads((run_dir / "config.json").read_text())
    translations: list[str] = []
    model = record.get("model", {})
    if "config" in model:
        kept = without_retired(model["config"], where)
        translations += [
            f"config.json model.config.{k} (True) dropped" for k in model["config"] if k not in kept
        ]
        model["config"] = kept
    data = record.get("data", {})
    if isinstance(data.get("manifest"), dict):
        data["manifest"], notes = on_current_schema(data["manifest"], where)
        translations += notes
    atomic_write_json(tmp / "config.json", record)
    source = run_dir / "checkpoints" / "best.pt"
    payload = torch.load(source, map_location="cpu", weights_only=True)
    stored = dict(payload["model_config"])
    payload["model_config"] = without_retired(stored, str(source))
    translations += [
        f"best.pt model_config.{k} (True) dropped"
        for k in stored
        if k not in payload["model_config"]
    ]
    torch.save(payload, tmp / "checkpoints" / "best.pt")
    provenance = {
        "source_run": str(run_dir),
        "source_commit": record.get("git_commit"),
        "source_best_pt_sha256": hashlib.sha256(source.read_bytes()).hexdigest(),
        "step": payload.get("step"),
        "translations": translations,
    }
    atomic_write_json(tmp / "published.json", provenance)
    shutil.rmtree(target, ignore_errors=True)
    tmp.rename(target)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sweep", type=Path, required=True, help="An ablate --folds output.")
    parser.add_argument("--out", type=Path, default=HERE)
    args = parser.parse_args()
    folds = sorted((args.sweep / "folds").glob("fold-*"), key=lambda p: int(p.name[5:]))
    if not folds:
        raise SystemExit(f"{args.sweep}: no folds/fold-<f> folders")
    for fold in folds:
        for name, prefix in RUN_KEYS.items():
            runs = sorted(fold.glob(f"runs/*/{prefix}*/checkpoints/best.pt"))
            if len(runs) != 1:
                raise SystemExit(f"{fold}: {len(runs)} runs match {prefix}*, expected one")
            run_dir = runs[0].parents[1]
            publish_run(run_dir, args.out / fold.name / name)
            print(f"{run_dir} -> {args.out / fold.name / name}")


if __name__ == "__main__":
    main()
