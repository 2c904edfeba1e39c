"""Python's cyclic garbage collector around a conversion's large allocations.

A conversion parses tens of megabytes of JSON (tables, map expansion files) into
millions of dicts and lists that live until the maps and tables are built. Each of
them counts towards the collector's thresholds, so the parse triggers full
collections, each of which walks every container allocated so far: repeated work on
objects that are never garbage (the parse and the map building make no reference
cycles). :func:`collector_paused` turns the collector off for such a block;
:func:`frozen_heap` moves everything alive into the collector's permanent generation
(``gc.freeze``) before the shard workers fork, so their collections skip the state
they inherit (and do not write to its pages, which would copy them). Neither changes a
value: they decide only when cycles are looked for, and objects are still freed when
their reference count drops to zero.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def collector_paused() -> Iterator[None]:
    """The cyclic collector off inside the block, back to its earlier state after it
    (also when the block raises); nested uses keep the outermost state."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


@contextmanager
def frozen_heap() -> Iterator[None]:
    """Every object alive at entry in the permanent generation (``gc.freeze``) for the
    block; at exit they go back to the oldest generation (``gc.unfreeze``), so cycles
    among them are collectable again. Objects frozen before entry are unfrozen too: the
    conversion is the only user of the permanent generation."""
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()
