"""The synthetic data recipe of ``trajbench demo`` and ``trajbench regress``: a seeded
synthetic nuScenes-format dataroot converted by the nuScenes converter (default
options) into a shard folder."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from trajbench.core.errors import ConfigError

if TYPE_CHECKING:
    from converters.synthetic import SynthConfig


def synthetic_shards(
    folder: Path,
    synth: SynthConfig,
    splits: Sequence[str],
    progress: bool = False,
    reuse: bool = False,
    announce: Callable[[str, Path], None] | None = None,
) -> Path:
    """Write ``folder/dataroot`` (:func:`converters.synthetic.write_dataroot` with
    ``synth``) and convert its ``splits`` into ``folder/shards``
    (:func:`converters.nuscenes.convert_nuscenes`, version ``synth.version``, default
    :class:`~converters.common.ConvertConfig`); returns the shard folder.

    With ``reuse``, a step whose output is there already is skipped: a dataroot whose
    marker file records the same ``scenes`` and ``seed`` (other settings: ConfigError),
    shards with a manifest. Without it both steps always run (an existing dataroot is
    refused by the generator). ``announce(step, path)`` is called before a step runs,
    with ``step`` = ``"synthesize"`` (path: the dataroot) or ``"convert"`` (the shards).
    """
    from converters.common import ConvertConfig
    from converters.nuscenes import convert_nuscenes
    from converters.synthetic import MARKER_FILE, write_dataroot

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
