"""The converged refinement's index stop (``PNCConfig.converged_ior_tol``, opt-in): the rounds of
a level end once one moved the kept index by less than the tolerance. Checked on a closed-form
profile: every point's "solve" returns the quadratic ``E(n) = a (n - n0)^2 + e0`` (its depths
unchanged, its exact slope), so the parabola search's answer and its solve count are known."""

from __future__ import annotations

import pytest
import torch

from torchrecon.errors import FormatError
from torchrecon.surface import pnc
from torchrecon.surface.pnc import PNCConfig

N0, A, E0 = 1.5037, 2.0, 1e-3


class Solves(list):
    """The indices solved, in order, and each solve's step limit (``steps``)."""

    def __init__(self) -> None:
        super().__init__()
        self.steps: list[int] = []


@pytest.fixture
def quadratic(monkeypatch):
    """``pnc._lbfgs_solve`` replaced by the closed-form profile; returns the indices solved
    (:class:`Solves`: with each solve's step limit)."""
    solved = Solves()

    def fake(D, n, radius, lv, cfg, steps, tol, patience):
        solved.append(float(n))
        solved.steps.append(int(steps))
        return A * (float(n) - N0) ** 2 + E0, D.clone(), 2.0 * A * (float(n) - N0)

    monkeypatch.setattr(pnc, "_lbfgs_solve", fake)
    return solved


def _search(cfg: PNCConfig, start: float, pairs: int = 1):
    D = [torch.zeros(2, 4, 4, dtype=torch.float64) for _ in range(pairs)]
    hist: list[list[dict]] = [[] for _ in range(pairs)]
    own = pairs > 1
    return pnc._converged_search(
        D, [start] * pairs if own else start, [0.05] * pairs, [None] * pairs, cfg, hist, None,
        -1, own_index=own,
    ), hist  # fmt: skip


def _cfg(tol: float) -> PNCConfig:
    return PNCConfig(
        refine_method="converged", refine_rounds=5, refine_ior=0.01, converged_ior_tol=tol
    )


def test_rounds_stop_once_the_index_holds(quadratic):
    # round 0 from 1.50: the points 1.49 and 1.51 and the exact vertex n0 (moved 0.0037 > tol);
    # round 1 from n0: n0 -+ 0.005 and the vertex n0 again, already solved (moved 0): stop
    (Ds, n), hist = _search(_cfg(1e-3), 1.50)
    assert n == pytest.approx(N0, abs=1e-12)
    assert len(hist[0]) == 2  # two round records, not five
    assert len(quadratic) == 1 + 3 + 2
    assert quadratic[:4] == pytest.approx([1.50, 1.49, 1.51, N0], abs=1e-12)


def test_off_solves_every_round_to_the_same_index(quadratic):
    (_, n), hist = _search(_cfg(0.0), 1.50)
    assert n == pytest.approx(N0, abs=1e-12)
    assert len(hist[0]) == 5
    assert len(quadratic) == 1 + 3 + 2 * 4  # every later round: n0 -+ h (its vertex is n0)


def test_a_tolerance_above_the_first_move_stops_after_one_round(quadratic):
    (_, n), hist = _search(_cfg(0.01), 1.50)  # moved 0.0037 < 0.01: one round
    assert n == pytest.approx(N0, abs=1e-12)
    assert len(hist[0]) == 1 and len(quadratic) == 4


def test_own_index_waits_for_every_pair(quadratic):
    # pair 0 starts at n0 (moves 0 in round 0), pair 1 at 1.49 (moves 0.0137): round 1 runs,
    # then both hold
    D = [torch.zeros(2, 4, 4, dtype=torch.float64) for _ in range(2)]
    hist: list[list[dict]] = [[], []]
    Ds, ns = pnc._converged_search(
        D, [N0, 1.49], [0.05, 0.05], [None, None], _cfg(1e-3), hist, None, -1, own_index=True
    )
    assert ns == pytest.approx([N0, N0], abs=1e-12)
    assert [len(h) for h in hist] == [2, 2]


def test_negative_tolerance_refused():
    with pytest.raises(FormatError, match="converged_ior_tol"):
        PNCConfig(converged_ior_tol=-0.001)


def test_the_later_levels_step_limit(quadratic):
    # converged_steps_later: the solves of a refinement level after the first of
    # refine_levels get their own step limit; the first level keeps converged_steps
    cfg = PNCConfig(
        refine_method="converged", refine_levels=(0, 1), refine_rounds=1, converged_steps=100,
        converged_steps_later=40,
    )  # fmt: skip
    assert [pnc._level_steps(cfg, li) for li in (0, 1, 2)] == [100, 40, 40]
    assert pnc._level_steps(cfg.replace(converged_steps_later=0), 1) == 100
    assert pnc._level_steps(cfg.replace(refine_levels=(1,)), 1) == 100  # the first level
    D = [torch.zeros(2, 4, 4, dtype=torch.float64)]
    for level, want in ((0, 100), (1, 40)):
        quadratic.steps.clear()
        pnc._converged_search(D, 1.50, [0.05], [None], cfg, None, None, level)
        assert quadratic.steps and set(quadratic.steps) == {want}
    with pytest.raises(FormatError, match="converged_steps_later"):
        PNCConfig(converged_steps_later=-1)
