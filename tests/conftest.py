"""Suite-wide settings and the shared fixtures.

Helper modules in tests/ (``shard_fixtures``, ``scenarionet_fixtures``) are imported by
their bare names: pyproject.toml puts tests/ on ``sys.path`` (``pythonpath``), so
``pytest tests/test_x.py`` works alone as well as in the whole suite.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import torch

from trajbench.converters.synthetic import SynthConfig, write_dataroot

# Tiny models on a 2-core machine: one intra-op thread is faster and deterministic.
torch.set_num_threads(1)
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")


@pytest.fixture(scope="module")
def one_torch_thread() -> Iterator[None]:
    """One torch thread for a whole test module, restored after it (a training test
    elsewhere may have set more): tiny tensors run ~15x faster on a busy 2-core machine.
    Use with ``pytestmark = pytest.mark.usefixtures("one_torch_thread")``."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def synthetic_dataroot(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small synthetic v1.0-trainval dataroot: 6 scenes, seed 0, all four locations.

    Its scenes (scene-0061, 0103, 0655, ...) put entries in all five prediction splits.
    Treat it as read-only: it is shared by every test of the session.
    """
    return write_dataroot(
        tmp_path_factory.mktemp("synthetic-dataroot"), SynthConfig(scenes=6, seed=0)
    )


# The real data sets live beside the checkout: <project root>/../shared/data (README there).
SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def in_ci() -> bool:
    """True when the CI environment variable is set to anything but "", 0, false or no
    (hosted CI services set CI=true; so does .ci/run)."""
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


def require_shared_data(name: str) -> Path:
    """``SHARED_DATA / name`` if that folder exists. Otherwise the calling test fails in CI
    (real-data tests must not vanish silently there) and is skipped locally, with the
    missing path as the reason either way."""
    path = SHARED_DATA / name
    if path.is_dir():
        return path
    reason = f"real data set {name!r} not found at {path}"
    if in_ci():
        pytest.fail(f"{reason}, and CI={os.environ['CI']!r} requires it", pytrace=False)
    pytest.skip(f"{reason} (outside CI this skips; with CI=true it fails)")


@pytest.fixture(scope="session")
def shared_data() -> Callable[[str], Path]:
    """``shared_data(name)``: the real data set ``../shared/data/<name>``, or a CI failure
    / local skip when it is missing (:func:`require_shared_data`). Every test that reads
    real data gets it through this fixture."""
    return require_shared_data
