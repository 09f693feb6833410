"""pairs.ior_agree: estimated pairs that disagree on the index are solved again at each of their
indices and all keep the one of lowest summed energy (one object, one material)."""

from __future__ import annotations

import dataclasses

import pytest

from tests.fullmodel.conftest import tiny_pair_schedule
from torchrecon.errors import TorchreconError
from torchrecon.fullmodel.pairs import PairSettings, pair_point_clouds
from torchrecon.fullmodel.pipeline import FullModelSettings


def _faked(monkeypatch, estimates, weights, refuse=None):
    """reconstruct_pairs whose estimated solves end at ``estimates[front view]`` and whose
    fixed-index solves at ``n`` have the energy ``weights[front] * (n - estimates[front])^2``
    (a parabola per pair, each at its own minimum), so the summed energy's best candidate is
    known in closed form; ``refuse = (front, n)`` makes that one solve a refusal. Returns the
    list of (front view, config) of every call."""
    import torchrecon.fullmodel.pairs as pairs_mod

    real = pairs_mod.reconstruct_pairs
    calls = []

    def fake(pairs, cfg, init_depths=None):
        front = round(float(pairs[0][0].turntable_angle) * 12 / (2 * 3.141592653589793))
        calls.append((front, cfg))
        if refuse is not None and front == refuse[0] and abs(cfg.ior_init - refuse[1]) < 1e-9:
            if not cfg.estimate_ior:
                raise TorchreconError("pair: refused (a test's refusal)")
        (out,) = real(pairs, cfg, init_depths=init_depths)
        if cfg.estimate_ior:
            return [dataclasses.replace(out, ior=estimates[front])]
        e = weights.get(front, 1.0) * (cfg.ior_init - estimates.get(front, cfg.ior_init)) ** 2
        return [dataclasses.replace(out, ior=cfg.ior_init, energy=e)]

    monkeypatch.setattr(pairs_mod, "reconstruct_pairs", fake)
    return calls


def _settings(**kw) -> PairSettings:
    base = dict(max_residual=None, pnc=tiny_pair_schedule(), stuck_ior=0.0, n_pairs=2)
    return PairSettings(**(base | kw))


@pytest.mark.parametrize(("w0", "w3", "chosen"), [(1.0, 3.0, 1.52), (3.0, 1.0, 1.46)])
def test_the_pairs_keep_the_index_of_lowest_summed_energy(monkeypatch, convex12, w0, w3, chosen):
    # two estimated pairs (fronts 0 and 3 of 12 views) at 1.46 and 1.52; with weights 1 and 3
    # the summed energy is 3 * 0.06^2 at 1.46 and 1 * 0.06^2 at 1.52: 1.52; swapped, 1.46
    est, w = {0: 1.46, 3: 1.52}, {0: w0, 3: w3}
    calls = _faked(monkeypatch, est, w)
    pts = pair_point_clouds(convex12, _settings(ior_agree=0.01, extra_pairs=1))
    fixed = [(f, c.ior_init) for f, c in calls if not c.estimate_ior]
    # every estimated pair at both candidates, then the extra pair at the chosen one
    assert sorted(fixed[:4]) == [(0, 1.46), (0, 1.52), (3, 1.46), (3, 1.52)]
    assert len(fixed) == 5 and fixed[4][1] == pytest.approx(chosen)
    assert pts.ior == pytest.approx([chosen] * 3)
    for st in pts.stats[:2]:
        ag = st["ior_agree"]
        assert ag["candidates"] == [1.46, 1.52] and ag["chosen"] == pytest.approx(chosen)
        # at 1.46 only pair 3 pays, at 1.52 only pair 0
        assert ag["energies"] == pytest.approx([w3 * 0.06**2, w0 * 0.06**2])
        assert st["ior_fixed"] is True and st["ior_estimated"] == pytest.approx(est[st["views"][0]])
        assert st["points"] == int((pts.pair == pts.stats.index(st)).sum()) > 0


def test_agreeing_pairs_are_not_solved_again(monkeypatch, convex12):
    calls = _faked(monkeypatch, {0: 1.50, 3: 1.505}, {0: 1.0, 3: 1.0})
    pts = pair_point_clouds(convex12, _settings(ior_agree=0.01))
    assert len(calls) == 2 and all(c.estimate_ior for _, c in calls)
    assert pts.ior == pytest.approx([1.50, 1.505])
    assert all("ior_agree" not in st for st in pts.stats)
    # off (None, the default): disagreeing pairs keep their own estimates
    calls = _faked(monkeypatch, {0: 1.46, 3: 1.52}, {0: 1.0, 3: 3.0})
    pts = pair_point_clouds(convex12, _settings())
    assert len(calls) == 2 and pts.ior == pytest.approx([1.46, 1.52])


def test_a_candidate_with_a_refused_pair_is_not_chosen(monkeypatch, convex12):
    # 1.52 has the lower summed energy, but pair 0 is refused there: 1.46
    calls = _faked(monkeypatch, {0: 1.46, 3: 1.52}, {0: 1.0, 3: 3.0}, refuse=(0, 1.52))
    pts = pair_point_clouds(convex12, _settings(ior_agree=0.01, coarse_fallback=False))
    assert len(calls) == 6
    assert pts.ior == pytest.approx([1.46, 1.46])
    ag = pts.stats[0]["ior_agree"]
    assert ag["chosen"] == pytest.approx(1.46) and ag["energies"][1] == float("inf")


@pytest.mark.parametrize("bad", [0.0, -0.01, 0.6])
def test_a_bad_ior_agree_is_one_clear_line(bad):
    with pytest.raises(TorchreconError) as e:
        PairSettings(ior_agree=bad)
    msg = str(e.value)
    assert "ior_agree" in msg and str(bad) in msg and "\n" not in msg
    with pytest.raises(TorchreconError) as e:
        FullModelSettings.from_dict({"pairs": {"ior_agree": "much"}}, "run.yaml")
    msg = str(e.value)
    assert "ior_agree" in msg and "run.yaml" in msg and "\n" not in msg
