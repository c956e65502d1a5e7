"""An expansion budget is kept exactly: the last launch pops only what is left of it
(``--max-expansions 50`` stopped after 63 when every launch popped 16)."""

from __future__ import annotations

import math

import pytest

from adp_ti import Planner
from adp_ti.scenes import paper_scene


@pytest.mark.parametrize("lazy", [False, True])
@pytest.mark.parametrize("budget", [50, 7])
def test_the_expansion_budget_is_exact(budget, lazy):
    p = Planner(paper_scene("high"), max_expansions=budget, lazy=lazy)
    r = p.plan((6.0, 6.0, math.radians(45)), (92.0, 142.0, math.radians(90)))
    assert r.status.value == "TIMED_OUT"
    assert r.stats["expansions"] == budget
    assert f"expansion budget of {budget} reached after {budget} expansions" in r.message
