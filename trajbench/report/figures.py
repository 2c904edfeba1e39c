"""Figures, saved atomically (PNG, SVG): few-shot curves and one-sample qualitative plots.

:func:`fewshot_figure` draws minADE, minFDE and MR (endpoint) against the training
ratio with bootstrap bands and the paper's published curve; :func:`sample_figure` draws
one :class:`SampleScene` in the style of the paper's Figs. 9-10. :func:`save_figure`
writes ``<stem>.<fmt>`` for each format (SVG without a date, so byte-stable).
"""

from __future__ import annotations

import io
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from trajbench.core.io import atomic_write_bytes, atomic_write_json
from trajbench.eval.bootstrap import Interval
from trajbench.eval.provenance import Provenance
from trajbench.report.table import Stat


def _figure_bytes(figure: Any, fmt: str, description: str | None = None) -> bytes:
    buffer = io.BytesIO()
    figure.savefig(
        buffer, format=fmt, dpi=150, bbox_inches="tight", metadata=_metadata(fmt, description)
    )
    return buffer.getvalue()


def _metadata(fmt: str, description: str | None) -> dict[str, Any] | None:
    """Per format: the provenance as the file's description (PNG ``Description`` text
    chunk, SVG ``Description``, PDF ``Subject``), and no creation date in SVG and PDF,
    which keeps their bytes stable between identical runs."""
    if fmt == "svg":
        return {"Date": None, **({"Description": description} if description else {})}
    if fmt == "pdf":
        return {"CreationDate": None, **({"Subject": description} if description else {})}
    if fmt == "png" and description:
        return {"Description": description, "Software": "trajbench"}
    return None


def save_figure(
    figure: Any,
    stem: Path,
    formats: Sequence[str] = ("png", "svg"),
    provenance: Provenance | None = None,
) -> list[Path]:
    """Save a matplotlib figure as ``<stem>.<fmt>`` for each format, atomically.

    With ``provenance``: its lines go into each file's metadata (:func:`_metadata`), not
    into the image, and into the sidecar ``<stem>.provenance.json`` (returned last)."""
    import matplotlib.pyplot as plt

    description = "; ".join(provenance.lines()) if provenance is not None else None
    paths = []
    for fmt in formats:
        path = stem.with_name(f"{stem.name}.{fmt}")
        atomic_write_bytes(path, _figure_bytes(figure, fmt, description))
        paths.append(path)
    plt.close(figure)
    if provenance is not None:
        sidecar = stem.with_name(f"{stem.name}.provenance.json")
        atomic_write_json(
            sidecar,
            {
                "figure": stem.name,
                "provenance": provenance.to_dict(),
                "provenance_lines": provenance.lines(),
            },
        )
        paths.append(sidecar)
    return paths


def _matplotlib() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


CURVE_METRICS = (
    ("minADE", "minADE (m)"),
    ("minFDE", "minFDE (m)"),
    ("MR_endpoint", "MR (endpoint, 2 m)"),
)


# the published tables' names of the curve metrics (the paper's MR is the endpoint one)
_PUBLISHED_KEYS = {"MR_endpoint": "MR"}


@dataclass
class CurvePoint:
    """One ratio of a few-shot curve: metric key ("minADE", "minFDE", "MR_endpoint") ->
    its Stat over seeds and, where per-sample metrics exist, its 95 % bootstrap
    interval (:func:`trajbench.eval.bootstrap.bootstrap_mean`, seeds and samples resampled)."""

    ratio: float
    values: dict[str, Stat]
    bands: dict[str, Interval] = field(default_factory=dict)


def fewshot_figure(
    k: int,
    points: Sequence[CurvePoint],
    full: Mapping[str, Stat] | None,
    paper: Mapping[float, Mapping[str, float]] | None,
    paper_full: Mapping[str, float | None] | None,
    provenance: Provenance,
    stem: Path,
    reference: Mapping[str, float] | None = None,
    reference_label: str = "constant velocity (baseline)",
) -> list[Path]:
    """minADE, minFDE and MR (endpoint) against the training ratio for one K (PNG, SVG).

    Measured points are means over seeds and samples; the shaded band around them is
    each point's 95 % bootstrap interval (``CurvePoint.bands``; seeds and samples
    resampled), drawn where it exists. The full-data result is a dashed line,
    ``reference`` (a baseline's value per metric) a dotted horizontal line, and the
    paper's published curve (nuScenes) is drawn in grey on the same axes with its
    full-data point, clearly labelled as published.
    """
    plt = _matplotlib()
    # a two-column paper's text width; the panels fill it
    figure, axes = plt.subplots(1, 3, figsize=(7.2, 2.9))
    ordered = sorted(points, key=lambda p: p.ratio)
    for axis, (metric, ylabel) in zip(axes, CURVE_METRICS, strict=True):
        xs = [100 * p.ratio for p in ordered if metric in p.values]
        ys = [p.values[metric].mean for p in ordered if metric in p.values]
        axis.plot(xs, ys, marker="o", color="tab:blue", label="measured (mean)")
        banded = [p for p in ordered if metric in p.bands]
        if banded:
            axis.fill_between(
                [100 * p.ratio for p in banded],
                [p.bands[metric].low for p in banded],
                [p.bands[metric].high for p in banded],
                color="tab:blue",
                alpha=0.2,
                linewidth=0,
                label="95 % bootstrap interval",
            )
        if reference and reference.get(metric) is not None:
            axis.axhline(
                float(reference[metric]),
                color="tab:orange",
                linestyle=":",
                linewidth=1.2,
                label=reference_label,
            )
        if full and metric in full:
            axis.axhline(
                full[metric].mean,
                color="tab:blue",
                linestyle="--",
                linewidth=1,
                label="measured, 100% data",
            )
        published_key = _PUBLISHED_KEYS.get(metric, metric)
        if paper:
            px = sorted(paper)
            py = [paper[r].get(published_key) for r in px]
            keep = [(100 * x, y) for x, y in zip(px, py, strict=True) if y is not None]
            if keep:
                axis.plot(
                    *zip(*keep, strict=True),
                    marker="s",
                    color="grey",
                    linestyle=":",
                    label="paper (published, nuScenes)",
                )
        paper_full_value = paper_full.get(published_key) if paper_full else None
        if paper_full_value is not None:
            axis.axhline(
                float(paper_full_value),
                color="grey",
                linestyle="-.",
                linewidth=1,
                label="paper, 100% data",
            )
        axis.set_xlabel("training data (%)", fontsize=8)
        axis.set_ylabel(f"{ylabel}, K={k}", fontsize=8)
        axis.tick_params(labelsize=7)
        axis.grid(alpha=0.3)
    # one legend for the three panels, below them: never over the data
    handles, labels = axes[0].get_legend_handles_labels()
    figure.legend(
        handles, labels, loc="lower center", ncol=min(len(labels), 4), fontsize=7,
        frameon=False, bbox_to_anchor=(0.5, 0.0),
    )  # fmt: skip
    figure.tight_layout(rect=(0.0, 0.08 + 0.05 * ((len(labels) - 1) // 4), 1.0, 1.0))
    # no title and no provenance in the image (a caption belongs to the paper): the
    # provenance is in the files' metadata and the sidecar
    return save_figure(figure, stem, ("png", "svg", "pdf"), provenance=provenance)


@dataclass
class SampleScene:
    """What one qualitative figure shows, in one frame (agent or global)."""

    sample_id: str
    lanes: list[np.ndarray]  # each [P, 2]
    history: np.ndarray  # [H, 2] target history
    future: np.ndarray  # [F, 2] ground truth (valid points only)
    predictions: np.ndarray  # [K, F, 2]
    probabilities: np.ndarray  # [K]
    neighbors: list[np.ndarray]  # each [H', 2] valid history points
    title: str = ""
    neighbor_types: list[int] = field(default_factory=list)  # AGENT_TYPES code per neighbour
    drivable: list[np.ndarray] = field(default_factory=list)  # exterior rings [P, 2] in view
    holes: list[np.ndarray] = field(default_factory=list)  # interior rings [P, 2]


# agent types as `trajbench inspect` draws them (vehicle, pedestrian, cyclist)
AGENT_COLOURS = {0: "#7b3294", 1: "#1a9641", 2: "#d95f02"}
AGENT_LABELS = {0: "vehicle", 1: "pedestrian", 2: "cyclist"}
DRIVABLE_COLOUR = "#eeeeee"
# one colour per mode, most probable first (tab10, the agent types' and history's hues last)
MODE_COLOURS = ("#d62728", "#17becf", "#8c564b", "#e377c2", "#bcbd22", "#ff7f0e", "#2ca02c",
                "#9467bd", "#7f7f7f", "#1f77b4")  # fmt: skip


def sample_figure(scene: SampleScene, stem: Path, formats: Sequence[str] = ("png",)) -> list[Path]:
    """A figure in the style of the paper's Figs. 9-10 for one sample.

    The drivable area (when the shards have maps) filled light grey, lane segments in
    grey, other agents' histories coloured by type as ``trajbench inspect`` draws them,
    the target's history in blue, the ground-truth future in black (dashed), and each of
    the K predicted trajectories in its own colour (:data:`MODE_COLOURS`), its
    end point numbered and its probability in the legend (line width grows with it).
    The legend sits outside the axes, right of the data.
    """
    plt = _matplotlib()
    figure, axis = plt.subplots(figsize=(7.5, 5.5))
    for ring in scene.drivable:
        axis.fill(ring[:, 0], ring[:, 1], color=DRIVABLE_COLOUR, zorder=0, linewidth=0)
    for ring in scene.holes:
        axis.fill(ring[:, 0], ring[:, 1], color="white", zorder=0, linewidth=0)
    if scene.drivable:
        axis.fill([], [], color=DRIVABLE_COLOUR, label="drivable area")
    for lane in scene.lanes:
        axis.plot(lane[:, 0], lane[:, 1], color="0.7", linewidth=1, zorder=1)
    labelled: set[int] = set()
    for i, track in enumerate(scene.neighbors):
        if len(track):
            kind = scene.neighbor_types[i] if i < len(scene.neighbor_types) else -1
            colour = AGENT_COLOURS.get(kind, "0.35")
            label = AGENT_LABELS.get(kind, "other agent")
            axis.plot(
                track[:, 0],
                track[:, 1],
                color=colour,
                linewidth=1.2,
                zorder=2,
                label=label if kind not in labelled else None,
            )
            labelled.add(kind)
            axis.scatter(track[-1:, 0], track[-1:, 1], color=colour, s=12, zorder=2)
    order = np.argsort(-scene.probabilities, kind="stable")
    p_max = float(scene.probabilities.max()) if scene.probabilities.size else 1.0
    for rank, mode in enumerate(order, start=1):
        trajectory, p = scene.predictions[mode], float(scene.probabilities[mode])
        path = np.vstack([scene.history[-1:], trajectory]) if len(scene.history) else trajectory
        colour = MODE_COLOURS[(rank - 1) % len(MODE_COLOURS)]
        axis.plot(
            path[:, 0],
            path[:, 1],
            color=colour,
            alpha=0.9,
            linewidth=0.8 + 2.2 * p / max(p_max, 1e-9),
            zorder=3,
            label=f"mode {rank}: p = {p:.2f}",
        )
        axis.annotate(
            str(rank),
            trajectory[-1],
            fontsize=7,
            color=colour,
            zorder=5,
            xytext=(2, 2),
            textcoords="offset points",
        )
    if len(scene.history):
        axis.plot(
            scene.history[:, 0],
            scene.history[:, 1],
            color="tab:blue",
            linewidth=2,
            marker="o",
            markersize=3,
            zorder=4,
            label="target history",
        )
    if len(scene.future):
        truth = (
            np.vstack([scene.history[-1:], scene.future]) if len(scene.history) else scene.future
        )
        axis.plot(
            truth[:, 0],
            truth[:, 1],
            color="black",
            linestyle="--",
            linewidth=2,
            zorder=4,
            label="ground truth",
        )
    # a square view around the target's history, future and predictions, 5 m margin
    extent = np.vstack(
        [
            scene.history.reshape(-1, 2),
            scene.future.reshape(-1, 2),
            scene.predictions.reshape(-1, 2),
        ]
    )
    low, high = extent.min(axis=0), extent.max(axis=0)
    centre, half = (low + high) / 2.0, max(15.0, float((high - low).max()) / 2.0 + 5.0)
    axis.set_xlim(centre[0] - half, centre[0] + half)
    axis.set_ylim(centre[1] - half, centre[1] + half)
    axis.set_aspect("equal", adjustable="box")
    axis.set_xlabel("x (m)")
    axis.set_ylabel("y (m)")
    axis.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    axis.set_title(scene.title or scene.sample_id, fontsize=8)
    figure.tight_layout()
    return save_figure(figure, stem, formats)


def safe_file_name(text: str) -> str:
    """``text`` with anything but letters, digits, ``-``, ``_`` and ``.`` replaced by ``_``."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text)[:120]
