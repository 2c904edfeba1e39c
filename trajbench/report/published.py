"""The paper's published numbers: ``leaderboards/published/<name>.json`` (status "published").

:func:`load_published` reads one table; the ``published_*`` helpers pick the rows the
studies compare against (ablation, few-shot, the full-data result, parameter counts).
"""

from __future__ import annotations

import json
from typing import Any

from trajbench import leaderboards
from trajbench.core.errors import ConfigError

# Package data (``leaderboards/__init__.py``): found in a non-editable install too.
LEADERBOARDS = leaderboards.data_dir()
PUBLISHED = LEADERBOARDS / "published"


def load_published(name: str) -> dict[str, Any]:
    """A published table from ``leaderboards/published/<name>.json`` (status "published")."""
    path = PUBLISHED / f"{name}.json"
    if not path.is_file():
        raise ConfigError(f"published table {name!r} not found: expected {path}")
    data: dict[str, Any] = json.loads(path.read_text())
    if data.get("status") != "published":
        raise ConfigError(f'{path}: expected "status": "published", got {data.get("status")!r}')
    return data


def published_ablation(k: int) -> dict[str, dict[str, Any]]:
    """The paper's ablation rows for K (5 or 10), keyed by variant; empty for other K."""
    name = {5: "table5_ablation_k5", 10: "table6_ablation_k10"}.get(k)
    if name is None:
        return {}
    return {row["variant"]: row for row in load_published(name)["rows"]}


def published_fewshot(k: int) -> dict[float, dict[str, Any]]:
    """The paper's few-shot rows for K (5 or 10), keyed by ratio; empty for other K."""
    name = {5: "table7_fewshot_k5", 10: "table8_fewshot_k10"}.get(k)
    if name is None:
        return {}
    return {round(float(row["ratio"]), 6): row for row in load_published(name)["rows"]}


def published_full_result(k: int) -> dict[str, Any] | None:
    """The paper's full-data Traj-LLM row (Table I for K=5, II for K=10)."""
    name = {5: "table1_comparison_k5", 10: "table2_comparison_k10"}.get(k)
    if name is None:
        return None
    for row in load_published(name)["rows"]:
        if row["model"] == "Traj-LLM":
            return dict(row)
    return None


def published_parameters() -> dict[str, int]:
    """Trainable parameters per variant from the paper's compute table (Table III)."""
    rows = load_published("table3_compute")["rows"]
    return {row["variant"]: int(row["trainable_parameters"]) for row in rows if row.get("variant")}
