"""Look at a converted shard folder: a summary table, and pictures of samples.

:func:`summarize` reads only the small columns of every shard and reports, per split:
samples; surrounding agents and lane segments per sample (mean / min / max); the
distribution of valid history points (1..5); the targets' current speed,
``v = ||p_0 - p_{-1}|| / 0.5 s`` from the last two history points (the devkit's
rule: the displacement to the previous annotation over the time between them; only
samples with a previous point), as mean and 10/50/90th percentiles; the share of
lane segments that are connectors; and the share of future steps with a lane label.

:func:`plot_samples` draws samples in their stored frame (agent frame: the target
heads along +y): lane segments (connectors in another colour, an arrowhead at each
segment's end showing the driving direction), the surrounding agents' histories, the
target's history and future, and the lane labels: every segment that some future step
is labelled with is drawn thick in its own colour, and each future point is filled
with the colour of its label's segment. A correct conversion shows the future running
along the highlighted segments, the agents on the lanes and the history ending at
(0, 0) heading up.
"""

from __future__ import annotations

import io
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from trajbench import schema
from trajbench.core.errors import ConfigError, DataError

SUMMARY_COLUMNS = (
    "neighbor_count",
    "lane_count",
    "target_history",
    "target_history_mask",
    "lane_is_connector",
    "lane_label",
)
AGENT_COLOURS = {0: "#7b3294", 1: "#1a9641", 2: "#d95f02"}  # vehicle, pedestrian, cyclist
LANE_COLOUR = "#9e9e9e"
CONNECTOR_COLOUR = "#4a90d9"
LABEL_COLOURS = (
    "#e41a1c",
    "#ff7f00",
    "#984ea3",
    "#4daf4a",
    "#a65628",
    "#f781bf",
    "#377eb8",
    "#999900",
    "#66c2a5",
    "#e7298a",
    "#1b9e77",
    "#7570b3",
)


@dataclass
class Stats:
    """mean / min / max of a count over samples."""

    mean: float
    min: int
    max: int

    @classmethod
    def of(cls, values: np.ndarray) -> Stats:
        if len(values) == 0:
            return cls(float("nan"), 0, 0)
        return cls(float(np.mean(values)), int(np.min(values)), int(np.max(values)))


@dataclass
class SplitSummary:
    split: str
    samples: int
    agents: Stats  # surrounding agents per sample
    lanes: Stats  # lane segments per sample
    history_points: dict[int, int]  # valid history points (incl. current) -> samples
    speed_mean: float  # m/s, current speed of targets with a previous point
    speed_percentiles: dict[int, float]  # 10, 50, 90
    speed_samples: int
    connector_share: float  # of lane segments
    labelled_share: float  # of valid future steps


@dataclass
class Summary:
    root: Path
    data_source: str
    source: str
    schema_version: str
    lane_segment_points: int
    splits: list[SplitSummary] = field(default_factory=list)


def _read_columns(root: Path, split: str, columns: Sequence[str]) -> pa.Table:
    """The given columns of every shard of a split, checked (see :func:`schema.read_split_columns`).

    The coordinate columns are read too, so that a non-finite value anywhere is reported.
    """
    checked = [*columns, *(c for c in schema.FLOAT_COLUMNS if c not in columns), "sample_id"]
    return schema.read_split_columns(root, split, list(dict.fromkeys(checked))).select(
        list(columns)
    )


def verify(root: Path, splits: Sequence[str] | None = None) -> dict[str, int]:
    """Check every shard's sha256 against the manifest; returns shards checked per split."""
    root = Path(root)
    manifest = schema.read_manifest(root)
    return {split: schema.verify_split(root, split) for split in _splits_of(root, manifest, splits)}


def _splits_of(root: Path, manifest: dict[str, Any], splits: Sequence[str] | None) -> list[str]:
    available = sorted(manifest.get("splits", {}))
    if not splits:
        return available
    unknown = [s for s in splits if s not in available]
    if unknown:
        raise DataError(f"{root}: no split(s) {unknown}; the manifest lists {available}")
    return list(splits)


def split_summary(root: Path, split: str) -> SplitSummary:
    """Statistics of one split (see the module docstring for each one)."""
    table = _read_columns(root, split, SUMMARY_COLUMNS)
    n = table.num_rows
    grid = schema.time_grid_of(table)
    h = grid.history_steps
    history = np.asarray(pc.list_flatten(table["target_history"]).to_numpy(), np.float64).reshape(
        n, h, 2
    )
    mask = np.asarray(
        pc.list_flatten(table["target_history_mask"]).to_numpy(zero_copy_only=False), bool
    )
    mask = mask.reshape(n, h)
    valid_points = mask.sum(axis=1)
    with_previous = mask[:, -1] & mask[:, -2]
    speeds = np.linalg.norm(history[with_previous, -1] - history[with_previous, -2], axis=-1)
    speeds = speeds / grid.step_s
    connectors = pc.list_flatten(table["lane_is_connector"]).to_numpy(zero_copy_only=False)
    labels = np.asarray(pc.list_flatten(table["lane_label"]).to_numpy(), np.int64)
    return SplitSummary(
        split=split,
        samples=n,
        agents=Stats.of(table["neighbor_count"].to_numpy()),
        lanes=Stats.of(table["lane_count"].to_numpy()),
        history_points={k: int(np.sum(valid_points == k)) for k in range(1, h + 1)},
        speed_mean=float(np.mean(speeds)) if len(speeds) else float("nan"),
        speed_percentiles={
            q: (float(np.percentile(speeds, q)) if len(speeds) else float("nan"))
            for q in (10, 50, 90)
        },
        speed_samples=int(len(speeds)),
        connector_share=float(np.mean(connectors)) if len(connectors) else float("nan"),
        labelled_share=float(np.mean(labels >= 0)) if len(labels) else float("nan"),
    )


def summarize(root: Path, splits: Sequence[str] | None = None) -> Summary:
    """Summary of a shard folder (all splits of its manifest, or the ones named)."""
    root = Path(root)
    manifest = schema.read_manifest(root)
    summary = Summary(
        root=root,
        data_source=str(manifest.get("data_source", manifest.get("source_label", "?"))),
        source=str(manifest.get("source", "?")),
        schema_version=str(manifest.get("schema_version", "?")),
        lane_segment_points=int(manifest.get("lane_segment_points", 0)),
    )
    for split in _splits_of(root, manifest, splits):
        summary.splits.append(split_summary(root, split))
    return summary


def summary_table(summary: Summary) -> Any:
    """The summary as a rich Table (one column per split)."""
    from rich.table import Table
    from rich.text import Text

    table = Table(
        title=Text(
            f"{summary.root}\n{summary.data_source} | source {summary.source} | "
            f"schema {summary.schema_version} | {summary.lane_segment_points} points per lane segment"
        ),
        show_lines=False,
    )
    table.add_column("", style="bold")
    for split in summary.splits:
        table.add_column(Text(split.split), justify="right")

    def row(name: str, values: list[str]) -> None:
        table.add_row(name, *values)

    def stats(s: Stats) -> str:
        return f"{s.mean:.1f} ({s.min}..{s.max})"

    row("samples", [str(s.samples) for s in summary.splits])
    row("surrounding agents / sample, mean (min..max)", [stats(s.agents) for s in summary.splits])
    row("lane segments / sample", [stats(s.lanes) for s in summary.splits])
    steps = max((max(s.history_points, default=0) for s in summary.splits), default=0)
    for k in range(steps, 0, -1):
        row(
            f"history: {k} of {steps} points",
            [
                f"{s.history_points.get(k, 0)} "
                f"({100 * s.history_points.get(k, 0) / max(s.samples, 1):.0f}%)"
                for s in summary.splits
            ],
        )
    row("speed now, mean (m/s)", [f"{s.speed_mean:.2f}" for s in summary.splits])
    row(
        "speed p10 / p50 / p90",
        [" / ".join(f"{s.speed_percentiles[q]:.1f}" for q in (10, 50, 90)) for s in summary.splits],
    )
    row("connector segments", [f"{100 * s.connector_share:.0f}%" for s in summary.splits])
    row(
        "future steps with a lane label", [f"{100 * s.labelled_share:.0f}%" for s in summary.splits]
    )
    return table


# ----------------------------------------------------------------------------- plots


def choose_indices(total: int, n: int, seed: int | None = None) -> list[int]:
    """The first ``n`` of ``total`` samples, or (``seed`` given) ``n`` drawn with
    ``numpy.random.default_rng(seed)`` without replacement, in file order."""
    if n < 0:
        raise ConfigError(f"number of plots must be >= 0, got {n}")
    n = min(n, total)
    if seed is None:
        return list(range(n))
    return sorted(int(i) for i in np.random.default_rng(seed).choice(total, size=n, replace=False))


def _safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text)[:120]


def draw_sample(sample: dict[str, Any], title: str = "") -> bytes:
    """One sample (reshaped, see :func:`trajbench.schema.reshape_row`) as PNG bytes."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    figure = Figure(figsize=(6.4, 6.4), dpi=100)
    FigureCanvasAgg(figure)
    ax = figure.add_subplot(1, 1, 1)
    lanes, lane_mask = sample["lane_points"], sample["lane_point_mask"]
    connector = sample["lane_is_connector"]
    labels = sample["lane_label"]
    labelled = [int(v) for v in dict.fromkeys(labels.tolist()) if v >= 0]
    colour_of = {seg: LABEL_COLOURS[i % len(LABEL_COLOURS)] for i, seg in enumerate(labelled)}

    for i in range(len(lanes)):
        pts = lanes[i][lane_mask[i]]
        if len(pts) == 0:
            continue
        colour = CONNECTOR_COLOUR if connector[i] else LANE_COLOUR
        ax.plot(pts[:, 0], pts[:, 1], color=colour, lw=0.8, alpha=0.8, zorder=1)
        if len(pts) >= 2 and np.linalg.norm(pts[-1] - pts[-2]) > 1e-6:
            ax.annotate(
                "",
                xy=tuple(pts[-1]),
                xytext=tuple(pts[-2]),
                zorder=1,
                arrowprops={
                    "arrowstyle": "-|>",
                    "color": colour,
                    "lw": 0.6,
                    "alpha": 0.8,
                    "mutation_scale": 7,
                },
            )
    for seg, colour in colour_of.items():
        pts = lanes[seg][lane_mask[seg]]
        ax.plot(
            pts[:, 0], pts[:, 1], color=colour, lw=4.0, alpha=0.45, zorder=2, solid_capstyle="round"
        )

    for j in range(int(sample["neighbor_count"])):
        mask = sample["neighbor_history_mask"][j]
        pts = sample["neighbor_history"][j][mask]
        colour = AGENT_COLOURS.get(int(sample["neighbor_type"][j]), "black")
        ax.plot(pts[:, 0], pts[:, 1], color=colour, lw=1.2, alpha=0.9, zorder=3)
        ax.scatter(pts[-1:, 0], pts[-1:, 1], s=14, color=colour, zorder=3)

    hist = sample["target_history"][sample["target_history_mask"]]
    future_mask = sample["target_future_mask"]
    future = sample["target_future"]
    ax.plot(hist[:, 0], hist[:, 1], "-o", color="black", ms=3, lw=1.8, zorder=5)
    ax.plot(
        np.r_[hist[-1:, 0], future[future_mask, 0]],
        np.r_[hist[-1:, 1], future[future_mask, 1]],
        "--",
        color="black",
        lw=1.0,
        zorder=5,
    )
    for t in np.flatnonzero(future_mask):
        face = colour_of.get(int(labels[t]), "white")
        ax.scatter(
            future[t, 0], future[t, 1], s=26, facecolor=face, edgecolor="black", lw=0.7, zorder=6
        )
    ax.scatter([0.0], [0.0], marker="*", s=140, color="gold", edgecolor="black", lw=0.7, zorder=7)

    # view: the target's motion with a margin, at least 60 m across, equal scale
    pts = np.concatenate([hist, future[future_mask], np.zeros((1, 2))])
    centre = (pts.min(axis=0) + pts.max(axis=0)) / 2
    half = max(float(np.max(pts.max(axis=0) - pts.min(axis=0))) / 2 + 15.0, 30.0)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, right of heading)" if sample.get("frame") == "agent" else "x (m)")
    ax.set_ylabel("y (m, heading)" if sample.get("frame") == "agent" else "y (m)")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.set_title(title or str(sample["sample_id"]), fontsize=8)
    handles = [
        Line2D([], [], color=LANE_COLOUR, lw=1, label="lane segment"),
        Line2D([], [], color=CONNECTOR_COLOUR, lw=1, label="connector segment"),
        Line2D([], [], color=LABEL_COLOURS[0], lw=4, alpha=0.45, label="labelled segment"),
        Line2D([], [], color="black", marker="o", ms=3, label="target history"),
        Line2D(
            [],
            [],
            color="black",
            ls="--",
            marker="o",
            mfc="white",
            ms=5,
            label="target future (fill: its label)",
        ),
        Line2D([], [], color=AGENT_COLOURS[0], label="vehicle"),
        Line2D([], [], color=AGENT_COLOURS[1], label="pedestrian"),
        Line2D([], [], color=AGENT_COLOURS[2], label="cyclist"),
    ]
    ax.legend(handles=handles, loc="lower right", fontsize=6, framealpha=0.8)
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100)
    return buffer.getvalue()


def plot_samples(
    root: Path,
    split: str | None,
    n: int,
    out_dir: Path,
    seed: int | None = None,
    sample_ids: Sequence[str] = (),
) -> list[Path]:
    """Draw ``n`` samples of ``split`` (default: the manifest's first split) as PNGs.

    Samples are the first ``n`` in file order, ``n`` drawn with ``seed``, or, when
    ``sample_ids`` is given, exactly those. Files: ``OUT/<k>_<sample_id>.png``, written
    atomically. Returns the paths.
    """
    root = Path(root)
    manifest = schema.read_manifest(root)
    split = split or _splits_of(root, manifest, None)[0]
    _splits_of(root, manifest, [split])
    table = schema.read_split(root, split)
    if sample_ids:
        ids = table["sample_id"].to_pylist()
        where = {sid: i for i, sid in enumerate(ids)}
        missing = [sid for sid in sample_ids if sid not in where]
        if missing:
            raise DataError(f"{root}/{split}: no sample(s) {missing}")
        chosen = [where[sid] for sid in sample_ids]
    else:
        chosen = choose_indices(table.num_rows, n, seed)
    points = schema.lane_segment_points_of(table)
    out_dir = Path(out_dir)
    paths = []
    for k, index in enumerate(chosen):
        sample = schema.reshape_row(table.slice(index, 1).to_pylist()[0], points)
        title = (
            f"{sample['sample_id']}\n{sample['scene_name']} | {sample['location']} | {split} | "
            f"{sample['neighbor_count']} agents, {sample['lane_count']} lane segments"
        )
        path = out_dir / f"{k:03d}_{_safe_name(str(sample['sample_id']))}.png"
        schema.atomic_write_bytes(path, draw_sample(sample, title))
        paths.append(path)
    return paths
