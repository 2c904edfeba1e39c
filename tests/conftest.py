"""Shared dataroot fixtures (only dataroot fixtures live here)."""

from __future__ import annotations

from pathlib import Path

import pytest

from converters.synthetic import SynthConfig, write_dataroot


@pytest.fixture(scope="session")
def synthetic_dataroot(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small synthetic v1.0-trainval dataroot: 6 scenes, seed 0, all four locations.

    Its scenes (scene-0061, 0103, 0655, ...) put entries in all five prediction splits.
    Treat it as read-only: it is shared by every test of the session.
    """
    return write_dataroot(
        tmp_path_factory.mktemp("synthetic-dataroot"), SynthConfig(scenes=6, seed=0)
    )
