"""The fused coarse search (PNCConfig.search_fused): the round's offset and index steps from one
best point, two packed solves a round. Its vertices on closed-form profiles, and on a small pair
the solves it makes, the index it reaches and the pairs packed against each pair alone."""

from __future__ import annotations

import pytest

from torchrecon.surface import packed, pnc
from torchrecon.surface.pnc import PNCConfig, reconstruct_pairs

CFG = PNCConfig(
    strides=(2, 1), iters=(6, 4), search_rounds=2, search_inner=4, refine_inner=3,
    denoise_window=0, ior_init=1.45,
)  # fmt: skip


def _separable(d: float, n: float, d0: float = 0.3e-3, n0: float = 1.51) -> float:
    """A closed-form energy: a parabola in the offset plus one in the index."""
    return 2.0 + 5e6 * (d - d0) ** 2 + 40.0 * (n - n0) ** 2


class TestFusedVertices:
    def test_a_separable_quadratic_is_solved_in_one_round(self):
        s, n, h = 0.5e-3, 1.5, 0.03
        cn = [n - h, n, n + h]
        e_c = _separable(0.0, n)
        e_off = [_separable(-s, n), _separable(s, n)]
        e_ior = [_separable(0.0, cn[0]), _separable(0.0, cn[2])]
        (d1, n1), (d2, n2), (d3, n3) = packed.fused_vertices(
            e_c, e_off, s, n, cn, e_ior, h, 1.05, 3.0
        )
        # the offset's vertex at the held index, the index's at the held offset, and both
        assert (d1, n1) == (pytest.approx(0.3e-3, abs=1e-12), n)
        assert (d2, n2) == (0.0, pytest.approx(1.51, abs=1e-12))
        assert (d3, n3) == (pytest.approx(0.3e-3, abs=1e-12), pytest.approx(1.51, abs=1e-12))
        assert _separable(d3, n3) == pytest.approx(2.0, abs=1e-12)

    def test_vertices_are_clipped_to_twice_the_steps(self):
        s, n, h = 0.1e-3, 1.4, 0.01  # both minima far outside the window
        cn = [n - h, n, n + h]
        verts = packed.fused_vertices(
            _separable(0.0, n), [_separable(-s, n), _separable(s, n)], s, n, cn,
            [_separable(0.0, cn[0]), _separable(0.0, cn[2])], h, 1.05, 3.0,
        )  # fmt: skip
        assert verts[2] == (pytest.approx(2 * s), pytest.approx(n + 2 * h))
        # and inside the index range
        verts = packed.fused_vertices(
            _separable(0.0, n), [_separable(-s, n), _separable(s, n)], s, n, cn,
            [_separable(0.0, cn[0]), _separable(0.0, cn[2])], h, 1.05, 1.405,
        )  # fmt: skip
        assert verts[2][1] == pytest.approx(1.405)

    def test_a_concave_profile_keeps_the_lowest_point(self):
        s, n, h = 0.5e-3, 1.5, 0.03
        verts = packed.fused_vertices(2.0, [1.0, 3.0], s, n, [n - h, n, n + h], [3.0, 1.5], h,
                                      1.05, 3.0)  # fmt: skip
        # the offset profile 1, 2, 3 is a line (not convex: the lowest end); the index
        # profile 3, 2, 1.5 is convex with its vertex at n + 1.5 h
        assert verts[0] == (-s, n)
        assert verts[1][1] == pytest.approx(n + 1.5 * h)
        concave = packed.fused_vertices(2.0, [1.0, 1.5], s, n, [n - h, n, n + h], [1.0, 1.5],
                                        h, 1.05, 3.0)  # fmt: skip
        assert concave[0] == (-s, n)  # not convex: the lowest of the three
        assert concave[1] == (0.0, n - h)

    def test_at_a_bound_only_the_offset_vertex(self):
        n, h = 3.0, 0.03
        cn = packed._ior_candidates(n, h, 1.05, 3.0)
        assert len({*cn}) == 2
        verts = packed.fused_vertices(2.0, [3.0, 3.0], 1e-3, n, cn, [2.5, 2.5], h, 1.05, 3.0)
        assert verts == [(0.0, n)]


class TestFusedSearch:
    def test_two_solves_a_round_and_the_index_moves_toward_the_truth(self, sphere32, monkeypatch):
        views = sphere32[3]
        calls: list[int] = []
        solve = packed._Bank.solve

        def counted(self, jobs, *a, **k):
            calls.append(len(jobs))
            return solve(self, jobs, *a, **k)

        monkeypatch.setattr(packed._Bank, "solve", counted)
        cfg = CFG.replace(estimate_ior=True, refine_rounds=0)
        seq = reconstruct_pairs([views], cfg, pack=True)[0]
        n_seq = list(calls)
        calls.clear()
        fus = reconstruct_pairs([views], cfg.replace(search_fused=True), pack=True)[0]
        n_fus = list(calls)
        # the thickness start (1 solve), then the first solve and per round 4 (sequential)
        # or 2 (fused) packed solves; fused: 4 problems, then 3 vertices per round
        assert len(n_seq) == 1 + 1 + 4 * CFG.search_rounds
        assert len(n_fus) == 1 + 1 + 2 * CFG.search_rounds
        assert n_fus[2:] == [4, 3] * CFG.search_rounds
        # both searches leave 1.45 toward the true 1.5 (this 32 px pair's schedule is short)
        trail = [h["ior"] for h in fus.history if h["optimizer"] == "search"]
        assert len(trail) == CFG.search_rounds
        assert all(b >= a for a, b in zip([1.45, *trail], trail, strict=False))
        assert trail[-1] > 1.46
        assert abs(fus.ior - 1.5) < 0.05 and abs(seq.ior - 1.5) < 0.05

    def test_packed_pairs_equal_each_pair_alone(self, sphere32, ellipsoid32):
        cfg = CFG.replace(search_fused=True)
        pairs = [sphere32[3], ellipsoid32[3]]
        both = reconstruct_pairs(pairs, cfg, pack=True)
        alone = [reconstruct_pairs([v], cfg, pack=True)[0] for v in pairs]
        for b, a in zip(both, alone, strict=True):
            assert b.ior == pytest.approx(a.ior, abs=1e-10)
            assert float((b.depth - a.depth).abs().max()) < 1e-10

    def test_one_shared_index_runs_the_sequential_search(self, sphere32, ellipsoid32):
        pairs = [sphere32[3], ellipsoid32[3]]
        a = reconstruct_pairs(pairs, CFG.replace(search_fused=True), pack=True, shared_ior=True)
        b = reconstruct_pairs(pairs, CFG, pack=True, shared_ior=True)
        assert [r.ior for r in a] == [r.ior for r in b]


def test_quick64f_preset_is_quick64r1_with_the_fused_search():
    """configs/surface/quick64f.yaml: quick64r1.yaml with search_fused and the 128 px round's
    solves capped at 50 steps; nothing else changed."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "configs" / "surface"
    cfg = PNCConfig.from_yaml(root / "quick64f.yaml")
    ref = PNCConfig.from_yaml(root / "quick64r1.yaml")
    diff = {k for k, v in cfg.to_dict().items() if ref.to_dict()[k] != v}
    assert diff == {"search_fused", "converged_steps_later"}
    assert cfg.search_fused and not PNCConfig().search_fused
    assert [pnc._level_steps(cfg, li) for li in range(3)] == [100, 50, 50]


def test_quick64r1c_preset_is_quick64r1_with_the_128px_cap():
    """configs/surface/quick64r1c.yaml: quick64r1.yaml with the 128 px round's solves capped at
    50 steps (the coarse search unchanged); nothing else changed."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "configs" / "surface"
    cfg = PNCConfig.from_yaml(root / "quick64r1c.yaml")
    ref = PNCConfig.from_yaml(root / "quick64r1.yaml")
    diff = {k for k, v in cfg.to_dict().items() if ref.to_dict()[k] != v}
    assert diff == {"converged_steps_later"}
    assert [pnc._level_steps(cfg, li) for li in range(3)] == [100, 50, 50]
    assert [pnc._level_steps(ref, li) for li in range(3)] == [100, 100, 100]
