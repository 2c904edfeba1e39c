"""trajbench's numbers kept as data (see ``leaderboards/README.md``).

This folder is a package only so that an installed trajbench (``pip install .``, not
editable) ships the files its commands read, as package data located with
:func:`trajbench.leaderboards.data_dir`:

- ``published/*.json``: the paper's tables (the "paper" columns of ``ablate``/``fewshot``);
- ``regression.json``: the baseline ``trajbench regress`` checks.

``results/`` (this project's measurements) is not shipped: it is what the commands write.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path


def data_dir() -> Path:
    """The folder of these files: the checkout's ``leaderboards/`` in an editable install,
    the installed package's folder otherwise."""
    return Path(str(files(__name__)))
