"""Selection criteria built from a selection record, and the evidence script's comparison."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from trajbench.core.errors import DataError
from trajbench.eval.run_record import DONE_FILE
from trajbench.harness.experiment.selection_record import (
    SELECTION_CRITERIA,
    SelectionRecord,
    criterion_errors,
    read_selection_record,
    record_k,
)

ROOT = Path(__file__).resolve().parents[1]


def _record() -> dict[str, np.ndarray]:
    # 3 evaluations x 4 samples. minADE_5 is best at the last step; minADE_1 is best at the
    # first step by a wider margin, so the sum picks step 0 while minADE_5 alone picks step 2.
    return {
        "step": np.array([10, 20, 30]),
        "sample_id": np.array(["a", "b", "c", "d"]),
        "minADE_5": np.array([[3.0] * 4, [2.5] * 4, [2.0] * 4]),
        "minADE_1": np.array([[4.0] * 4, [6.0] * 4, [7.0] * 4]),
        "brier_minFDE_5": np.array([[5.0] * 4, [4.0] * 4, [4.5] * 4]),
    }


def test_record_k_is_the_largest_minade_k() -> None:
    assert record_k(_record()) == 5
    with pytest.raises(DataError):
        record_k({"step": np.array([1])})


def test_criterion_errors_hand_made() -> None:
    record = _record()
    assert np.array_equal(criterion_errors(record, "minADE_K"), record["minADE_5"])
    summed = criterion_errors(record, "minADE_K+minADE_1")
    assert summed[:, 0].tolist() == [7.0, 8.5, 9.0]
    assert int(np.argmin(summed.mean(axis=1))) == 0
    assert int(np.argmin(criterion_errors(record, "minADE_K").mean(axis=1))) == 2
    assert int(np.argmin(criterion_errors(record, "brier_minFDE_K").mean(axis=1))) == 1
    with pytest.raises(ValueError, match="unknown selection criterion"):
        criterion_errors(record, "minFDE_K")
    del record["brier_minFDE_5"]
    with pytest.raises(DataError, match="brier_minFDE_5"):
        criterion_errors(record, "brier_minFDE_K")
    assert set(SELECTION_CRITERIA) == {"minADE_K", "minADE_K+minADE_1", "brier_minFDE_K"}


def test_evidence_script_compares_criteria_on_the_same_halves(tmp_path: Path) -> None:
    run = tmp_path / "runs" / "trajllm-full-k5-f1-s0"
    run.mkdir(parents=True)
    data = _record()
    record = SelectionRecord([str(s) for s in data["sample_id"]])
    for e, step in enumerate(data["step"]):
        record.append(
            int(step), {k: v[e] for k, v in data.items() if k not in ("step", "sample_id")}
        )
    record.write(run)
    (run / DONE_FILE).write_text("")
    assert read_selection_record(run / "selection_per_sample.npz")["minADE_1"].shape == (3, 4)
    spec = importlib.util.spec_from_file_location(
        "selection_evidence", ROOT / "scripts" / "selection_evidence.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = tmp_path / "evidence.md"
    argv = [str(tmp_path / "runs"), "--halves", "20", "--out", str(out)]
    assert module.main([*argv, "--criteria", *SELECTION_CRITERIA]) == 0
    text = out.read_text()
    # Every sample is identical, so every half gives the full-split numbers exactly:
    # minADE_K picks the last step (gain 0 on both); the sum picks step 0: minADE_5 gain
    # 2.0 - 3.0 = -1.0, minADE_1 gain 7.0 - 4.0 = +3.0; brier picks step 1: -0.5 and +1.0.
    assert "| minADE_K | +0.000 (0/1) | +0.000 (0/1) |" in text
    assert "| minADE_K+minADE_1 | -1.000 (0/1) | +3.000 (1/1) |" in text
    assert "| brier_minFDE_K | -0.500 (0/1) | +1.000 (1/1) |" in text
