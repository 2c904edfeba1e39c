"""Tables for a paper: what their cells say and that the files parse back."""

from __future__ import annotations

from types import SimpleNamespace

from trajbench.harness.options import too_short_to_tell
from trajbench.report import tables


def test_a_run_with_too_few_evaluations_reads_too_short_to_tell() -> None:
    # S = 40: the rule compares the best up to step 32 with the best overall
    assert too_short_to_tell([20, 40], 40)  # one evaluation on each side
    assert too_short_to_tell([8, 16, 24, 32, 40], 40)  # four before 32, one after
    assert not too_short_to_tell([8, 16, 24, 32, 36, 40], 40)
    assert not too_short_to_tell(list(range(2, 41, 2)), 40)  # eval_every = S / 20
    short = SimpleNamespace(converged=tables.TOO_SHORT)
    yes = SimpleNamespace(converged=True)
    assert tables.converged_text([short, short]) == "too short to tell"
    assert tables.converged_text([yes, short, yes]) == "too short to tell (1 of 3 seeds)"
    assert tables.converged_text([yes]) == "yes"
