"""The synthetic data recipes of ``trajbench demo`` and ``trajbench regress``: a seeded
synthetic nuScenes-format dataroot converted by the nuScenes converter, or a seeded
synthetic AV2 dataset converted by the AV2 converter (default options), into a shard
folder."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from trajbench.core.errors import ConfigError

if TYPE_CHECKING:
    from trajbench.converters.av2.synthetic import Av2SynthConfig
    from trajbench.converters.synthetic import SynthConfig


def synthetic_shards(
    folder: Path,
    synth: SynthConfig,
    splits: Sequence[str],
    progress: bool = False,
    reuse: bool = False,
    announce: Callable[[str, Path], None] | None = None,
) -> Path:
    """Write ``folder/dataroot`` (:func:`trajbench.converters.synthetic.write_dataroot` with
    ``synth``) and convert its ``splits`` into ``folder/shards``
    (:func:`trajbench.converters.nuscenes.convert_nuscenes`, version ``synth.version``, default
    :class:`~trajbench.converters.common.ConvertConfig`); returns the shard folder.

    With ``reuse``, a step whose output is there already is skipped: a dataroot whose
    marker file records the same ``scenes`` and ``seed`` (other settings: ConfigError),
    shards with a manifest. Without it both steps always run (an existing dataroot is
    refused by the generator). ``announce(step, path)`` is called before a step runs,
    with ``step`` = ``"synthesize"`` (path: the dataroot) or ``"convert"`` (the shards).
    """
    from trajbench.converters.common import ConvertConfig
    from trajbench.converters.nuscenes import convert_nuscenes
    from trajbench.converters.synthetic import MARKER_FILE, write_dataroot

    dataroot = Path(folder) / "dataroot"
    shards = Path(folder) / "shards"
    marker = dataroot / MARKER_FILE
    if reuse and marker.is_file():
        written = json.loads(marker.read_text())
        if (written.get("scenes"), written.get("seed")) != (synth.scenes, synth.seed):
            raise ConfigError(
                f"{dataroot} holds a synthetic dataroot with other settings ({marker}); "
                "use another --out or delete it"
            )
    else:
        if announce is not None:
            announce("synthesize", dataroot)
        write_dataroot(dataroot, synth)
    if not (reuse and (shards / "manifest.json").is_file()):
        if announce is not None:
            announce("convert", shards)
        convert_nuscenes(
            dataroot,
            shards,
            version=synth.version,
            splits=tuple(splits),
            config=ConvertConfig(),
            progress=progress,
        )
    return shards


def synthetic_av2_shards(
    folder: Path,
    synth: Av2SynthConfig,
    splits: Sequence[str],
    progress: bool = False,
    reuse: bool = False,
    announce: Callable[[str, Path], None] | None = None,
) -> Path:
    """Write ``folder/av2`` (:func:`trajbench.converters.av2.synthetic.write_av2_dataset` with
    ``synth``: AV2's layout, the ``trajbench synth --format av2`` files) and convert its
    ``splits`` into ``folder/shards`` (:func:`trajbench.converters.av2.convert_av2`, the focal
    tracks, default :class:`~trajbench.converters.common.ConvertConfig`, on the AV2 grid); returns
    the shard folder. ``reuse`` and ``announce`` as in :func:`synthetic_shards` (the
    marker records the seed and the scenarios per split)."""
    from trajbench.converters.av2 import convert_av2
    from trajbench.converters.av2.synthetic import write_av2_dataset
    from trajbench.converters.common import ConvertConfig
    from trajbench.core.sources import SYNTHETIC_MARKER

    root = Path(folder) / "av2"
    shards = Path(folder) / "shards"
    marker = root / SYNTHETIC_MARKER
    wanted = {"train": synth.train, "val": synth.val, "test": synth.test}
    if reuse and marker.is_file():
        written = json.loads(marker.read_text())
        if (written.get("seed"), written.get("scenarios")) != (synth.seed, wanted):
            raise ConfigError(
                f"{root} holds a synthetic AV2 dataset with other settings ({marker}); "
                "use another --out or delete it"
            )
    else:
        if root.exists() and any(root.iterdir()):
            raise ConfigError(f"{root} is not empty; use another --out or delete it")
        if announce is not None:
            announce("synthesize", root)
        write_av2_dataset(root, synth)
    if not (reuse and (shards / "manifest.json").is_file()):
        if announce is not None:
            announce("convert", shards)
        convert_av2(root, shards, splits=tuple(splits), config=ConvertConfig(), progress=progress)
    return shards
