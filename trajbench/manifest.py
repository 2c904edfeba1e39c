"""The typed ``manifest.json`` record, under its public import path.

It lives in :mod:`trajbench.schema.manifest` (the shard readers check shards against it,
so it sits in the schema package); see that module for the fields and the rules.
"""

from __future__ import annotations

from trajbench.schema.manifest import (
    MANIFEST_FILE,
    Manifest,
    ShardEntry,
    SplitCount,
    as_manifest,
    read_manifest,
)

__all__ = ["MANIFEST_FILE", "Manifest", "ShardEntry", "SplitCount", "as_manifest", "read_manifest"]
