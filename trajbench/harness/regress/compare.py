"""A measurement against the baseline: :func:`compare` (the tolerance and the status of
each metric), :func:`failed`, :func:`unfailable` and the plain-text table
(:func:`render`)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from trajbench.harness.regress.config import DEFAULT_TOLERANCE, metric_kind


@dataclass
class Comparison:
    name: str
    baseline: float | None
    measured: float | None
    allowed: float
    status: str  # ok | worse | better | missing | new

    @property
    def change(self) -> float | None:
        if self.baseline is None or self.measured is None:
            return None
        return self.measured - self.baseline


def compare(measured: Mapping[str, float], baseline: Mapping[str, Any]) -> list[Comparison]:
    """Every metric of the baseline against the measurement (see :mod:`trajbench.harness.regress`):
    ``allowed`` is the floor ``abs + rel * |b|``, or the baseline's measured
    ``spread["allowed"][name]`` where that is larger (Traj-LLM's metrics)."""
    tolerance = {**DEFAULT_TOLERANCE, **baseline.get("tolerance", {})}
    spread: Mapping[str, float] = (baseline.get("spread") or {}).get("allowed", {})
    expected: Mapping[str, float] = baseline["metrics"]
    out: list[Comparison] = []
    for name in sorted(set(expected) | set(measured)):
        limits = tolerance[metric_kind(name)]
        b = expected.get(name)
        m = measured.get(name)
        allowed = float(limits["abs"]) + float(limits["rel"]) * abs(b if b is not None else 0.0)
        allowed = max(allowed, float(spread.get(name, 0.0)))
        if b is None:
            status = "new"
        elif m is None or not math.isfinite(m):
            status = "missing"
        elif m > b + allowed:
            status = "worse"
        elif m < b - allowed:
            status = "better"
        else:
            status = "ok"
        out.append(Comparison(name, b, m, allowed, status))
    return out


def unfailable(metrics: Mapping[str, float], tolerance: Mapping[str, Any]) -> list[str]:
    """The miss rates (fractions, at most 1) that could never be ``worse``: those with
    ``b + allowed >= 1``, a baseline at or within its tolerance of the bound."""
    limits = {**DEFAULT_TOLERANCE, **tolerance}["rate"]
    return sorted(
        name
        for name, b in metrics.items()
        if metric_kind(name) == "rate"
        and b + float(limits["abs"]) + float(limits["rel"]) * abs(b) >= 1.0
    )


def failed(comparisons: list[Comparison]) -> bool:
    return any(c.status in ("worse", "missing") for c in comparisons)


def render(comparisons: list[Comparison], only: tuple[str, ...] | None = None) -> str:
    """A plain-text table: metric, baseline, measured, change, allowed, status."""
    rows = [c for c in comparisons if only is None or c.status in only]
    header = ("metric", "baseline", "measured", "change", "allowed", "status")

    def number(value: float | None, sign: bool = False) -> str:
        if value is None:
            return "-"
        return f"{value:+.4f}" if sign else f"{value:.4f}"

    cells = [header] + [
        (
            c.name,
            number(c.baseline),
            number(c.measured),
            number(c.change, True),
            f"±{c.allowed:.4f}",
            c.status.upper() if c.status in ("worse", "missing") else c.status,
        )
        for c in rows
    ]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    lines = [
        "  ".join(
            v.ljust(w) if i == 0 else v.rjust(w)
            for i, (v, w) in enumerate(zip(r, widths, strict=True))
        )
        for r in cells
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
