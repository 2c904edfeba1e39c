"""The data sources trajbench knows and every label it gives them, in one place.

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
