"""Suite-wide settings and the shared dataroot fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from converters.synthetic import SynthConfig, write_dataroot

# Tiny models on a 2-core machine: one intra-op thread is faster and deterministic.
torch.set_num_threads(1)
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")


@pytest.fixture(scope="session")
def synthetic_dataroot(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small synthetic v1.0-trainval dataroot: 6 scenes, seed 0, all four locations.

    Its scenes (scene-0061, 0103, 0655, ...) put entries in all five prediction splits.
    Treat it as read-only: it is shared by every test of the session.
    """
    return write_dataroot(
        tmp_path_factory.mktemp("synthetic-dataroot"), SynthConfig(scenes=6, seed=0)
    )
