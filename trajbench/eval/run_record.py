"""A run directory's records, written and read here only: ``config.json`` (:class:`RunRecord`),
``DONE`` (:class:`RunDone`) and ``metrics.json`` / ``metrics.csv`` (:func:`write_metrics`).

The trainer (:func:`trajbench.harness.experiment.train`) fills them in; evaluation, the sweeps
and the reports read them back through :meth:`RunRecord.read` / :meth:`RunDone.read`.
No torch here: the records are plain JSON.

``config.json``::

    {"run": RunConfig.to_dict(),              the per-run fields + "training" options
     "model": {"name", "config", "backbone", "trainable_parameters", "total_parameters"},
     "data": {"shards", "source", "source_kind", "manifest", "train_split",
              "selection_split", "report_split", "fraction", <sample counts>,
              "lane_segment_points"},
     "training": {"optimizer", "steps", "steps_per_epoch", "epochs", ...},
     "git_commit": ..., "trajbench_version": ...}

Older records are read as they are: a training option stored flat in ``run`` (before
``run.training`` existed) is found by :meth:`RunRecord.setting`, a key this module does
not know is kept in ``extra`` (and written back unchanged), a missing section is empty.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from trajbench import schema
from trajbench.core.errors import DataError

CONFIG_FILE = "config.json"
DONE_FILE = "DONE"
METRICS_FILE = "metrics.json"
METRICS_CSV = "metrics.csv"

_MISSING = object()


def _read_object(path: Path, what: str) -> Mapping[str, Any]:
    """A JSON object from ``path``; DataError naming the file otherwise."""
    values = schema.read_json(path, what)
    if not isinstance(values, Mapping):
        raise DataError(f"{path}: the {what} is not a JSON object")
    return values


def _section(values: Mapping[str, Any], key: str) -> dict[str, Any]:
    value = values.get(key)
    return dict(value) if isinstance(value, Mapping) else {}


@dataclass
class RunRecord:
    """``config.json``: how a run was configured, what it trained and on which data.

    ``run`` is the resolved :class:`~trajbench.harness.experiment.RunConfig` (``to_dict``),
    ``model`` the built model's description, ``data`` the data source and sample
    counts, ``training`` the derived training facts (epochs, batch per rank...)."""

    run: dict[str, Any] = field(default_factory=dict)
    model: dict[str, Any] = field(default_factory=dict)
    data: dict[str, Any] = field(default_factory=dict)
    training: dict[str, Any] = field(default_factory=dict)
    git_commit: str | None = None
    trajbench_version: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)  # keys of other (older) records

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of ``config.json``."""
        return {
            "run": self.run,
            "model": self.model,
            "data": self.data,
            "training": self.training,
            "git_commit": self.git_commit,
            "trajbench_version": self.trajbench_version,
            **self.extra,
        }

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> RunRecord:
        own = {f.name for f in fields(cls)} - {"extra"}
        return cls(
            run=_section(values, "run"),
            model=_section(values, "model"),
            data=_section(values, "data"),
            training=_section(values, "training"),
            git_commit=values.get("git_commit"),
            trajbench_version=values.get("trajbench_version"),
            extra={k: v for k, v in values.items() if k not in own},
        )

    @classmethod
    def read(cls, run_dir: Path | str) -> RunRecord:
        """``RUN/config.json``; :class:`DataError` when it is missing or not JSON."""
        path = Path(run_dir) / CONFIG_FILE
        if not path.is_file():
            raise DataError(f"{run_dir}: no {CONFIG_FILE}; is this a trajbench run directory?")
        return cls.from_dict(_read_object(path, "run config"))

    def write(self, run_dir: Path | str) -> None:
        schema.atomic_write_json(Path(run_dir) / CONFIG_FILE, self.to_dict())

    def setting(self, name: str, default: Any = _MISSING) -> Any:
        """A run setting: ``run.<name>``, else ``run.training.<name>``.

        Raises :class:`DataError` when neither holds it and no default is given."""
        if name in self.run:
            return self.run[name]
        training = self.run.get("training")
        if isinstance(training, Mapping) and name in training:
            return training[name]
        if default is _MISSING:
            raise DataError(f"the run's config.json records no {name!r}")
        return default

    @property
    def trainable_parameters(self) -> int | None:
        """``model.trainable_parameters`` (None when not recorded)."""
        value = self.model.get("trainable_parameters")
        return value if isinstance(value, int) and not isinstance(value, bool) else None

    @property
    def backbone(self) -> str | None:
        value = self.model.get("backbone")
        return None if value is None else str(value)

    @property
    def model_config(self) -> dict[str, Any]:
        value = self.model.get("config")
        return dict(value) if isinstance(value, Mapping) else {}


def recorded_setting(record: Mapping[str, Any], name: str, default: Any = _MISSING) -> Any:
    """A run setting from config.json's object: ``run.<name>``, else ``run.training.<name>``
    (:meth:`RunRecord.setting`).

    Raises :class:`DataError` when neither holds it and no default is given."""
    return RunRecord.from_dict(record).setting(name, default)


_NOT_KEYS = frozenset({"extra", "recorded"})  # RunDone fields that are not DONE keys


@dataclass
class RunDone:
    """``DONE``: written last by the trainer, so a run counts as finished only with it.

    The reported checkpoint (``best`` on a selection split, else ``last``) with its step
    and metrics, how it was selected, ``converged``
    (:func:`trajbench.harness.options.converged`) with the rule, the budget, and the final
    step's metrics. Older files may lack keys (None here) or hold others (``extra``);
    ``recorded`` names the keys the file held, so that a key recorded as null and a key
    not recorded at all stay apart (empty for a record built in memory)."""

    best_step: int | None = None
    best_metrics: dict[str, Any] | None = None
    reported_checkpoint: str | None = None
    selection: str | None = None
    selection_split: str | None = None
    report_split: str | None = None
    converged: bool | None = None
    convergence: dict[str, Any] | None = None
    steps: int | None = None
    early_stopped: bool | None = None
    final_step: int | None = None
    final_metrics: dict[str, Any] | None = None
    final_train: dict[str, Any] | None = None
    finished: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    recorded: frozenset[str] = field(default=frozenset(), repr=False, compare=False)

    def to_dict(self) -> dict[str, Any]:
        values = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in _NOT_KEYS}
        return {**values, **self.extra}

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> RunDone:
        own = {f.name for f in fields(cls)} - _NOT_KEYS
        return cls(
            **{k: v for k, v in values.items() if k in own},
            extra={k: v for k, v in values.items() if k not in own},
            recorded=frozenset(values),
        )

    @classmethod
    def read(cls, run_dir: Path | str) -> RunDone | None:
        """``RUN/DONE``, or None when the run has not finished (no file).
        :class:`DataError` when the file is not a JSON object."""
        path = Path(run_dir) / DONE_FILE
        return cls.from_dict(_read_object(path, "DONE record")) if path.is_file() else None

    def write(self, run_dir: Path | str) -> None:
        schema.atomic_write_json(Path(run_dir) / DONE_FILE, self.to_dict())


def is_finished(run_dir: Path | str) -> bool:
    """Whether the run wrote its ``DONE`` file."""
    return (Path(run_dir) / DONE_FILE).is_file()


def write_metrics(run_dir: Path, history: list[dict[str, Any]], summary: Mapping[str, Any]) -> None:
    """metrics.json (``{"evaluations": history, **summary}``) and metrics.csv: one row per
    evaluation: step, epoch, lr, seconds, samples/s, ``train_<loss>`` (mean since the
    previous evaluation) and ``select_<metric>`` (on the selection split, when there is one)."""
    schema.atomic_write_json(run_dir / METRICS_FILE, {"evaluations": history, **summary})
    fixed = ["step", "epoch", "lr", "seconds", "train_samples_per_second"]
    columns: list[str] = list(fixed)
    for row in history:
        for group in ("train", "select"):
            for key in row.get(group) or {}:
                name = f"{group}_{key}"
                if name not in columns:
                    columns.append(name)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for row in history:
        flat: dict[str, Any] = {c: row.get(c) for c in fixed}
        for group in ("train", "select"):
            flat.update({f"{group}_{key}": value for key, value in (row.get(group) or {}).items()})
        writer.writerow(flat)
    schema.atomic_write_bytes(run_dir / METRICS_CSV, buffer.getvalue().encode())
