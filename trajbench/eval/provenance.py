"""Where a result came from: code commit, date, data source, backbone, command.

Every table and figure trajbench writes names what produced it, so a number can be
traced back and reproduced. The helpers here gather those facts; none of them guess:
what cannot be determined is reported as such (for example ``"unknown (no git
checkout)"``), never replaced by a plausible default.
"""

from __future__ import annotations

import datetime as _dt
import shlex
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from trajbench.core.errors import DataError
from trajbench.core.sources import (
    SOURCES,
    TABLE_NUSCENES_FULL,
    TABLE_NUSCENES_MINI,
    TABLE_SCENARIONET,
    TABLE_SCENARIONET_MINI,
    TABLE_SYNTHETIC,
)
from trajbench.schema.manifest import Manifest

REPO_ROOT = Path(__file__).resolve().parents[2]

# Labels of the data sources trajbench knows (defined in trajbench.core.sources), by ``source``.
DATA_SOURCE_SYNTHETIC = TABLE_SYNTHETIC
DATA_SOURCE_SCENARIONET_MINI = TABLE_SCENARIONET_MINI
DATA_SOURCE_SCENARIONET = TABLE_SCENARIONET
DATA_SOURCE_NUSCENES_MINI = TABLE_NUSCENES_MINI
DATA_SOURCE_NUSCENES_FULL = TABLE_NUSCENES_FULL

# Provenance.extra entry naming the Traj-LLM model-config fields a sweep set with
# --model-option ("mode_target=soft"; "none" without any): tables and figures state it.
MODEL_OPTIONS_KEY = "model options"

_MINI_SPLITS = frozenset({"mini_train", "mini_val"})
_MINI_VERSION = "v1.0-mini"


def git_commit(repo: Path | None = None) -> str:
    """The checked-out commit (short hash), with ``-dirty`` when tracked files changed.

    Returns ``"unknown (no git checkout)"`` when ``repo`` is not inside a git work tree
    or git is not installed.
    """
    where = str(repo or REPO_ROOT)
    try:
        head = subprocess.run(
            ["git", "-C", where, "rev-parse", "--short=12", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", where, "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown (no git checkout)"
    return f"{head}-dirty" if dirty else head


def utc_now() -> str:
    """The current time, UTC, ISO 8601 to the second (e.g. ``2025-01-31T12:00:00Z``)."""
    return (
        _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")
    )


def command_line(argv: Sequence[str] | None = None) -> str:
    """The command that is running, shell-quoted, with the program shown as ``trajbench``."""
    args = list(sys.argv if argv is None else argv)
    if args and Path(args[0]).name in {"trajbench", "__main__.py", "cli.py"}:
        args[0] = "trajbench"
    return " ".join(shlex.quote(a) for a in args)


@dataclass(frozen=True)
class DataSource:
    """What a shard folder holds: ``label`` is the human-readable name used in tables.

    ``kind`` is one of ``synthetic``, ``scenarionet``, ``nuscenes`` (the schema's
    ``source`` column); ``mini`` says whether it is the nuScenes v1.0-mini subset.
    """

    kind: str
    label: str
    mini: bool
    root: str
    splits: dict[str, int] = field(default_factory=dict)


def _source_column(root: Path) -> set[str]:
    """The distinct values of the ``source`` column over every split folder's first shard."""
    import pyarrow.parquet as pq

    found: set[str] = set()
    for folder in sorted(p for p in root.iterdir() if p.is_dir()):
        shards = sorted(folder.glob("shard-*.parquet"))
        if shards:
            column = pq.read_table(shards[0], columns=["source"]).column("source")
            found.update(str(v) for v in column.unique().to_pylist())
    return found


def data_source(root: Path | str) -> DataSource:
    """Identify the data behind a shard folder from its manifest and ``source`` column.

    Read through the typed :class:`~trajbench.schema.manifest.Manifest`: the kind is its
    ``source`` (else the shards' ``source`` column), and the data is the nuScenes
    v1.0-mini subset when its ``nuscenes_version`` is ``v1.0-mini`` or, without a
    version, when its ``data_source`` names v1.0-mini (the ScenarioNet converter's
    "real nuScenes v1.0-mini via ScenarioNet") or every split is a mini split.

    - ``synthetic``, or a nuScenes conversion whose manifest ``data_source`` says
      synthetic (a `trajbench synth` dataroot) -> "synthetic"
    - a registered source (:data:`trajbench.core.sources.SOURCES`) -> its
      :meth:`~trajbench.core.sources.SourceSpec.label`: ``scenarionet`` "real
      nuScenes-mini via ScenarioNet" when mini, else "real nuScenes via ScenarioNet";
      ``nuscenes`` "real nuScenes v1.0-mini" when mini, else "full nuScenes (v1.0-trainval)"

    Raises :class:`DataError` when the folder has no manifest or mixes sources.
    """
    root = Path(root)
    manifest = Manifest.read(root)
    sources = {manifest.source} if manifest.source is not None else _source_column(root)
    if len(sources) != 1:
        raise DataError(
            f"{root}: cannot tell the data source (manifest 'source' and shard 'source' "
            f"column give {sorted(sources) or 'nothing'})"
        )
    kind = sources.pop()
    splits = manifest.sample_counts()
    split_names = set(splits) or {p.name for p in root.iterdir() if p.is_dir() and p.name != "maps"}
    declared_data = (manifest.data_source or "").lower()
    version = manifest.dataset_version
    if version is not None:
        mini = version == _MINI_VERSION
    else:
        mini = _MINI_VERSION in declared_data or (bool(split_names) and split_names <= _MINI_SPLITS)
    if kind == "synthetic" or declared_data.startswith("synthetic"):
        # `trajbench synth` dataroots pass through the nuScenes converter, which says so
        kind, label = "synthetic", DATA_SOURCE_SYNTHETIC
    elif kind in SOURCES:
        label = SOURCES[kind].label(mini)
    else:
        label = kind
    return DataSource(kind=kind, label=label, mini=mini, root=str(root), splits=splits)


def backbone_description(backbone: str | None, pretrained: bool | None) -> str:
    """``"<backbone> (pretrained)"`` / ``"(random init)"``; ``"none"`` without a backbone."""
    if not backbone:
        return "none"
    if pretrained is None:
        return f"{backbone} (pretrained: unknown)"
    return f"{backbone} ({'pretrained' if pretrained else 'random init'})"


@dataclass
class Provenance:
    """The facts printed under every table: what data, model, settings, code and when."""

    data_source: str
    backbone: str
    preset: str
    seeds: list[int]
    commit: str
    date: str
    command: str
    extra: dict[str, str] = field(default_factory=dict)

    def lines(self) -> list[str]:
        """One ``key: value`` line per fact: the fixed facts in this order, then the extra ones
        sorted by key (the order a table's JSON keeps, so a sidecar rewritten from it is the
        same file)."""
        out = [
            f"data source: {self.data_source}",
            f"backbone: {self.backbone}",
            f"preset: {self.preset}",
            f"seeds: {', '.join(str(s) for s in self.seeds) if self.seeds else 'none'}",
            f"commit: {self.commit}",
            f"date: {self.date}",
            f"command: {self.command}",
        ]
        out.extend(f"{k}: {v}" for k, v in sorted(self.extra.items()))
        return out

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
