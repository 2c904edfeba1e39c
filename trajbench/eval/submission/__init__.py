"""Benchmark submission files: write them from predictions, read and check them, score
them against the shards' ground truth.

- :mod:`.truth`: :class:`GroundTruth`, the targets of a split with each benchmark's keys;
- :mod:`.nuscenes`: the nuScenes prediction-challenge JSON;
- :mod:`.av2`: the Argoverse 2 ``ChallengeSubmission`` Parquet;
- :mod:`.export`: a run's ``predictions_<split>.parquet`` as either file;
- :mod:`.score`: either file scored, with each metric's convention.
"""

from trajbench.eval.submission.av2 import read_av2, score_av2, world_probabilities, write_av2
from trajbench.eval.submission.export import (
    FORMATS,
    export_arrays,
    export_run,
    read_predictions,
)
from trajbench.eval.submission.nuscenes import (
    nuscenes_records,
    read_nuscenes,
    score_nuscenes,
    write_nuscenes,
)
from trajbench.eval.submission.score import score_file, submission_format
from trajbench.eval.submission.truth import GroundTruth

__all__ = [
    "FORMATS",
    "GroundTruth",
    "export_arrays",
    "export_run",
    "nuscenes_records",
    "read_av2",
    "read_nuscenes",
    "read_predictions",
    "score_av2",
    "score_file",
    "score_nuscenes",
    "submission_format",
    "world_probabilities",
    "write_av2",
    "write_nuscenes",
]
