"""`trajbench score` refuses a bad submission: exit 2, one ``error:`` line naming the
file and the first offending record, for either format.

Ground truth: the shard fixture (tests/shard_fixtures.py; 8 targets per scene, so as
AV2 scenarios each has 8 tracks: the multi-agent layout). The AV2-format files here
use the shards' 12 steps (the scorer takes F from the shards; av2's own reader needs
60 and is exercised in test_submission_av2.py).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from shard_fixtures import write_shard_folder

from trajbench.cli.app import app
from trajbench.eval.submission import GroundTruth, nuscenes_records, write_av2, write_nuscenes

SPLIT = "mini_val"


@pytest.fixture(scope="module")
def shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_shard_folder(tmp_path_factory.mktemp("score-shards"), {SPLIT: 16}, with_maps=False)


@pytest.fixture(scope="module")
def truth(shards: Path) -> GroundTruth:
    return GroundTruth.from_shards(shards, SPLIT)


def _predictions(truth: GroundTruth, k: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """k modes around the truth (offsets 0.5, 1.5, 2.5 m), probabilities 0.5 / 0.3 / 0.2."""
    offsets = np.array([0.5, 1.5, 2.5, 3.5][:k])
    traj = truth.future[:, None] + offsets[None, :, None, None] * np.array([1.0, 0.0])
    probs = np.repeat(np.array([0.5, 0.3, 0.2, 0.0][:k])[None], len(truth), axis=0)
    return traj, probs


def _score(args: list[str], monkeypatch, capsys) -> tuple[int, str, str]:
    monkeypatch.setattr(sys, "argv", ["trajbench", "score", *args])
    capsys.readouterr()
    try:
        app()
        code = 0
    except SystemExit as done:
        code = done.code if isinstance(done.code, int) else 1
    captured = capsys.readouterr()
    return code, captured.out, " ".join(captured.err.split())


def _refused(path: Path, shards: Path, monkeypatch, capsys, *needles: str) -> str:
    code, _, err = _score(
        [str(path), "--shards", str(shards), "--split", SPLIT], monkeypatch, capsys
    )
    assert code == 2, err
    assert err.startswith("error:") and "Traceback" not in err and str(path) in err, err
    for needle in needles:
        assert needle in err, (needle, err)
    return err


# ----------------------------------------------------------------------------- nuScenes


def _nuscenes(truth: GroundTruth) -> list[dict]:
    traj, probs = _predictions(truth)
    return nuscenes_records(truth.instance, truth.sample, traj, probs)


def test_a_good_nuscenes_file_scores_by_hand(tmp_path, shards, truth, monkeypatch, capsys) -> None:
    """Mode 0 runs 0.5 m beside the truth at every step: minADE_1 = minFDE_1 = 0.5, no
    miss; the top 3 include it too."""
    path = tmp_path / "good.json"
    write_nuscenes(path, _nuscenes(truth))
    code, out, err = _score(
        [str(path), "--shards", str(shards), "--split", SPLIT], monkeypatch, capsys
    )
    assert code == 0, err
    scores = json.loads(out)
    assert scores["metrics"]["minADE_1"] == pytest.approx(0.5, abs=1e-6)
    assert scores["metrics"]["MR_nuscenes_1"] == 0.0
    assert scores["ks"] == [1] and scores["ks_left_out"] == [5, 10]  # 3 modes only
    assert "nuScenes" in scores["conventions"]["MR_nuscenes_1"]


@pytest.mark.parametrize(
    ("case", "needles"),
    [
        ("missing", ("no record for", "mini_val-inst0015_mini_val-samp0015")),
        ("extra", ("record 16", "not an entry of")),
        ("duplicated", ("record 16", "duplicated (first at record 3)")),
        ("shape", ("record 2", "expected [K][12][2]")),
        ("modes", ("record 0", "26 modes, the challenge allows 25")),
        ("nan", ("record 5", "non-finite")),
        ("probabilities", ("record 1", "3 probabilities for 2 modes")),
    ],
)
def test_bad_nuscenes_files_are_refused(
    case, needles, tmp_path, shards, truth, monkeypatch, capsys
) -> None:
    records = _nuscenes(truth)
    if case == "missing":
        records = records[:-1]
    elif case == "extra":
        records.append({**records[0], "instance": "someone-else"})
    elif case == "duplicated":
        records.append(records[3])
    elif case == "shape":
        records[2]["prediction"] = [mode[:11] for mode in records[2]["prediction"]]
    elif case == "modes":
        records[0]["prediction"] = [records[0]["prediction"][0]] * 26
        records[0]["probabilities"] = [1 / 26] * 26
    elif case == "nan":
        records[5]["prediction"][1][4][0] = float("nan")
    elif case == "probabilities":
        records[1]["prediction"] = records[1]["prediction"][:2]
    path = tmp_path / f"{case}.json"
    path.write_text(json.dumps(records))  # json writes NaN as the devkit's files could
    _refused(path, shards, monkeypatch, capsys, *needles)


# ----------------------------------------------------------------------------- AV2


def _av2(tmp_path: Path, truth: GroundTruth, name: str = "good.parquet") -> Path:
    traj, probs = _predictions(truth)
    path = tmp_path / name
    write_av2(path, truth.scenario, truth.track, traj, probs)
    return path


def _rewrite(path: Path, edit) -> Path:
    frame = pq.read_table(path).to_pandas()
    frame = edit(frame)
    out = path.with_name("edited.parquet")
    frame.to_parquet(out, index=False)
    return out


def test_a_good_av2_file_scores_by_hand(tmp_path, shards, truth, monkeypatch, capsys) -> None:
    """Best world = mode 0 (0.5 m for every track): world minFDE 0.5, brier 0.5 + 0.5^2."""
    path = _av2(tmp_path, truth)
    code, out, err = _score(
        [str(path), "--shards", str(shards), "--split", SPLIT], monkeypatch, capsys
    )
    assert code == 0, err
    scores = json.loads(out)
    assert scores["task"] == "multi-agent" and scores["num_scenarios"] == 2
    assert scores["metrics"]["av2_world_minFDE_3"] == pytest.approx(0.5, abs=1e-6)
    assert scores["metrics"]["av2_world_brier_minFDE_3"] == pytest.approx(0.75, abs=1e-6)
    assert scores["metrics"]["av2_world_MR_3"] == 0.0
    assert "AV2" in scores["conventions"]["av2_minADE_3"]


def _drop_track(frame):
    return frame[frame.track_id != "mini_val-inst0003"]


def _drop_scenario(frame):
    return frame[frame.scenario_id != "scene-0001"]


def _extra_track(frame):
    extra = frame.iloc[:3].copy()
    extra["track_id"] = "stranger"
    import pandas as pd

    return pd.concat([frame, extra])


def _duplicate_row(frame):
    import pandas as pd

    return pd.concat([frame, frame.iloc[[4]]])


def _short_trajectory(frame):
    frame = frame.copy()
    frame.at[frame.index[7], "predicted_trajectory_x"] = frame.iloc[7].predicted_trajectory_x[:11]
    return frame


def _unnormalised(frame):
    frame = frame.copy()
    frame["probability"] = frame["probability"] * 1.5
    return frame


def _non_finite(frame):
    frame = frame.copy()
    y = np.array(frame.iloc[2].predicted_trajectory_y)
    y[3] = np.inf
    frame.at[frame.index[2], "predicted_trajectory_y"] = y
    return frame


@pytest.mark.parametrize(
    ("edit", "needles"),
    [
        (_drop_track, ("missing track", "track mini_val-inst0003")),
        (_drop_scenario, ("missing scenario", "scenario scene-0001")),
        (_extra_track, ("row 48", "track stranger", "not a target")),
        (_duplicate_row, ("track mini_val-inst0001", "4 rows", "a world has one probability")),
        (_short_trajectory, ("row 7", "[11, 12] x / y values, expected 12 each")),
        (_unnormalised, ("scenario scene-0000", "not 1")),
        (_non_finite, ("row 2", "non-finite")),
    ],
)
def test_bad_av2_files_are_refused(
    edit, needles, tmp_path, shards, truth, monkeypatch, capsys
) -> None:
    path = _rewrite(_av2(tmp_path, truth), edit)
    _refused(path, shards, monkeypatch, capsys, *needles)


def test_an_extra_scenario_is_refused(tmp_path, shards, truth, monkeypatch, capsys) -> None:
    import pandas as pd

    def edit(frame):
        extra = frame.iloc[:3].copy()
        extra["scenario_id"] = "scene-9999"
        return pd.concat([extra, frame])

    path = _rewrite(_av2(tmp_path, truth), edit)
    _refused(path, shards, monkeypatch, capsys, "row 0", "scenario scene-9999", "not in")


def test_tracks_must_share_world_probabilities(
    tmp_path, shards, truth, monkeypatch, capsys
) -> None:
    def edit(frame):
        frame = frame.copy()
        rows = frame.index[frame.track_id == "mini_val-inst0002"]
        frame.loc[rows, "probability"] = [0.6, 0.2, 0.2]
        return frame

    path = _rewrite(_av2(tmp_path, truth), edit)
    _refused(
        path, shards, monkeypatch, capsys, "track mini_val-inst0002", "a world has one probability"
    )
