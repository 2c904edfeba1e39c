"""The data sources trajbench knows, in one registry: :data:`SOURCES`.

A source is one folder under ``converters/`` (its :class:`~trajbench.converters.common.protocol.Converter`)
plus one :class:`SourceSpec` entry in :data:`SOURCES`, which names the converter by
import path (``"trajbench.converters.nuscenes:CONVERTER"``, resolved by the CLI only, so this ground
module imports nothing above it) and gives the labels tables print for its data. The CLI's
``--source`` choices, the table labels (:func:`trajbench.eval.provenance.data_source`) and
the docs all read this registry.

Two wordings exist today, both kept here verbatim (changing either changes written
files): the ``data_source`` a converter writes into the manifest (the ``MANIFEST_*``
labels and the two ``*_manifest_label`` functions), and the label a table prints under
its numbers (the ``TABLE_*`` labels, chosen by :func:`trajbench.eval.provenance.data_source`).
For the same real nuScenes-mini data via ScenarioNet the manifest says
``"real nuScenes v1.0-mini via ScenarioNet"`` and a table ``"real nuScenes-mini via
ScenarioNet"``. A ground module: it imports nothing from trajbench.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from trajbench.core.errors import ConfigError

# the file `trajbench synth` writes at a dataroot's root; its presence marks the dataroot synthetic
SYNTHETIC_MARKER = "SYNTHETIC.json"

# --------------------------------------------------------------------------- manifest labels

MANIFEST_SYNTHETIC_DATAROOT = "synthetic nuScenes-format dataroot"
MANIFEST_SCENARIONET_SUFFIX = " via ScenarioNet"


def nuscenes_manifest_label(version: str, synthetic: bool) -> str:
    """The nuScenes converter's ``data_source``: the synthetic label, else ``"nuScenes <version>"``."""
    return MANIFEST_SYNTHETIC_DATAROOT if synthetic else f"nuScenes {version}"


def scenarionet_manifest_label(
    datasets: Sequence[str], versions: Sequence[str], synthetic: bool = False
) -> str:
    """``"real nuScenes v1.0-mini via ScenarioNet"`` or ``"ScenarioNet <dataset>"``.

    Scenarios whose metadata says ``synthetic`` (trajbench's exporter run on a `trajbench
    synth` dataroot) give ``"synthetic nuScenes-format dataroot via ScenarioNet"``.
    """
    kinds = sorted(set(datasets))
    if synthetic:
        return MANIFEST_SYNTHETIC_DATAROOT + MANIFEST_SCENARIONET_SUFFIX
    if kinds == ["nuscenes"] and versions and all("mini" in v for v in versions):
        return "real nuScenes v1.0-mini" + MANIFEST_SCENARIONET_SUFFIX
    if kinds == ["nuscenes"] and versions and all("trainval" in v for v in versions):
        return "real nuScenes v1.0-trainval" + MANIFEST_SCENARIONET_SUFFIX
    return "ScenarioNet " + "+".join(kinds)


# --------------------------------------------------------------------------- table labels

TABLE_SYNTHETIC = "synthetic"
TABLE_SCENARIONET_MINI = "real nuScenes-mini via ScenarioNet"
TABLE_SCENARIONET = "real nuScenes via ScenarioNet"
TABLE_NUSCENES_MINI = "real nuScenes v1.0-mini"
TABLE_NUSCENES_FULL = "full nuScenes (v1.0-trainval)"
TABLE_AV2 = "Argoverse 2 motion forecasting"


# --------------------------------------------------------------------------- the registry


@dataclass(frozen=True)
class SourceSpec:
    """One data source: the manifest's and the shards' ``source`` value, where its
    converter is, and the labels a table prints for its data.

    - ``converter``: ``"package.module:ATTRIBUTE"``, an object implementing
      :class:`trajbench.converters.common.protocol.Converter`;
    - ``table_label``: the label of the source's data; ``table_label_mini``: the label
      when the shards hold the nuScenes v1.0-mini subset (None: the same label);
    - ``summary``: one line for ``--help`` and the docs.
    """

    name: str
    converter: str
    summary: str
    table_label: str
    table_label_mini: str | None = None

    def label(self, mini: bool) -> str:
        """The table label of this source's data (mini or not)."""
        return self.table_label_mini if mini and self.table_label_mini else self.table_label


SOURCES: dict[str, SourceSpec] = {
    spec.name: spec
    for spec in (
        SourceSpec(
            name="nuscenes",
            converter="trajbench.converters.nuscenes:CONVERTER",
            summary="a nuScenes dataroot: v1.0 JSON tables, map expansion, prediction split",
            table_label=TABLE_NUSCENES_FULL,
            table_label_mini=TABLE_NUSCENES_MINI,
        ),
        SourceSpec(
            name="scenarionet",
            converter="trajbench.converters.scenarionet:CONVERTER",
            summary="a folder of ScenarioNet scenario pickles (read by a restricted unpickler)",
            table_label=TABLE_SCENARIONET,
            table_label_mini=TABLE_SCENARIONET_MINI,
        ),
        SourceSpec(
            name="av2",
            converter="trajbench.converters.av2:CONVERTER",
            summary="an Argoverse 2 motion-forecasting folder: scenario Parquet + map archive",
            table_label=TABLE_AV2,
        ),
    )
}
SOURCE_NAMES: tuple[str, ...] = tuple(SOURCES)


def source_spec(name: str) -> SourceSpec:
    """The registered source ``name``; a :class:`ConfigError` listing them otherwise."""
    if name not in SOURCES:
        raise ConfigError(f"unknown source {name!r}; use one of {list(SOURCE_NAMES)}")
    return SOURCES[name]
