"""Where no pair point is near, the loop's model goes back toward the hull (``unseen_hull``)."""

from __future__ import annotations

import pytest
import torch

from tests.fullmodel.synthetic import synthetic_turntable
from torchrecon.errors import TorchreconError
from torchrecon.fullmodel.pairs import PairPoints
from torchrecon.fullmodel.pipeline import FullModelSettings, hold_unseen, reconstruct_full
from torchrecon.surface.synthetic import SyntheticRig, trace_view


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_hold_unseen_keeps_the_move_near_data_and_the_start_far_from_it(dtype):
    # one data point at the origin, radius 1: vertices at 0.5, 1.5, 1.75 and 3 from it keep
    # all, half, a quarter and none of their moves
    data = torch.zeros(1, 3, dtype=dtype)
    d = torch.tensor([0.5, 1.5, 1.75, 3.0], dtype=dtype)
    x_start = torch.stack([d, torch.zeros_like(d), torch.zeros_like(d)], -1)
    move = torch.tensor([[0.0, 0.2, 0.0], [0.0, -0.4, 0.0], [0.0, 0.0, 0.8], [0.0, 1.0, 1.0]])
    x = x_start + move.to(dtype)  # moved across: the distance is measured at x, not x_start
    dist = x.norm(dim=-1)
    w_expect = (2 - dist).clamp(0, 1)
    held, w = hold_unseen(x, x_start, data, 1.0)
    assert held.dtype == dtype and w.dtype == dtype and held.shape == x.shape
    torch.testing.assert_close(w, w_expect)
    torch.testing.assert_close(held, x_start + w_expect[:, None] * move.to(dtype))
    assert float(w[0]) == 1.0 and float(w[3]) == 0.0
    torch.testing.assert_close(held[0], x[0], rtol=0, atol=0)
    torch.testing.assert_close(held[3], x_start[3], rtol=0, atol=0)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_hold_unseen_keeps_a_far_move_with_max_move(dtype):
    # every vertex 3 from the only data point (radius 1: all held without max_move); moves of
    # 0.5, 1.0, 1.5, 2.0 and 4.0 with max_move 1 keep none, none, half, all and all of the move
    data = torch.zeros(1, 3, dtype=dtype)
    size = torch.tensor([0.5, 1.0, 1.5, 2.0, 4.0], dtype=dtype)
    # the start 3 from the data on x, the move along y: the moved vertex is farther still
    x_start = torch.stack([torch.full_like(size, 3.0), torch.zeros_like(size), size * 0], -1)
    move = torch.stack([torch.zeros_like(size), size, torch.zeros_like(size)], -1)
    x = x_start + move
    held, w = hold_unseen(x, x_start, data, 1.0)
    torch.testing.assert_close(held, x_start, rtol=0, atol=0)  # all held without it
    held, w = hold_unseen(x, x_start, data, 1.0, max_move=1.0)
    torch.testing.assert_close(w, torch.tensor([0.0, 0.0, 0.5, 1.0, 1.0], dtype=dtype))
    torch.testing.assert_close(held, x_start + w[:, None] * move)
    torch.testing.assert_close(held[3:], x[3:], rtol=0, atol=0)
    # near the data the distance's weight still keeps the move, whatever its size
    near = torch.tensor([[0.3, 0.0, 0.0]], dtype=dtype)
    held, w = hold_unseen(near + 0.1, near, data, 1.0, max_move=1.0)
    assert float(w[0]) == 1.0


def test_the_move_rule_acts_only_where_the_nearby_data_lie_deep():
    # two far-moved vertices (3 from the data, moved by 4 with max_move 1): the one whose 16
    # nearest data points lie 3 deep inside the hull is kept, the one among shallow points held
    dtype = torch.float64
    g = torch.Generator().manual_seed(0)
    deep_pts = torch.rand(16, 3, generator=g, dtype=dtype) * 0.1  # about the origin
    shallow_pts = deep_pts + torch.tensor([100.0, 0.0, 0.0], dtype=dtype)
    data = torch.cat([deep_pts, shallow_pts])
    depth = torch.cat([torch.full((16,), 3.0, dtype=dtype), torch.full((16,), 0.2, dtype=dtype)])
    x_start = torch.tensor([[3.0, 0.0, 0.0], [103.0, 0.0, 0.0]], dtype=dtype)
    x = x_start + torch.tensor([[0.0, 4.0, 0.0], [0.0, 4.0, 0.0]], dtype=dtype)
    held, w = hold_unseen(x, x_start, data, 1.0, 1.0, data_depth=depth, min_depth=2.5)
    torch.testing.assert_close(w, torch.tensor([1.0, 0.0], dtype=dtype))
    torch.testing.assert_close(held[0], x[0], rtol=0, atol=0)
    torch.testing.assert_close(held[1], x_start[1], rtol=0, atol=0)
    # without the depth gate both are kept; a gate above every depth holds both
    _, w = hold_unseen(x, x_start, data, 1.0, 1.0)
    assert w.tolist() == [1.0, 1.0]
    _, w = hold_unseen(x, x_start, data, 1.0, 1.0, data_depth=depth, min_depth=5.0)
    assert w.tolist() == [0.0, 0.0]
    for kw in ({"data_depth": depth}, {"min_depth": 1.0}):
        with pytest.raises(TorchreconError) as e:
            hold_unseen(x, x_start, data, 1.0, 1.0, **kw)
        assert "data_depth and min_depth" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(TorchreconError) as e:
        hold_unseen(x, x_start, data, 1.0, None, data_depth=depth, min_depth=1.0)
    assert "max_move" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(TorchreconError) as e:
        FullModelSettings(unseen_hull_move_depth=-1.0)
    assert "unseen_hull_move_depth" in str(e.value) and "\n" not in str(e.value)


def test_hold_unseen_bad_input_is_one_clear_line():
    x = torch.zeros(4, 3, dtype=torch.float64)
    for args, word in (
        ((x, x, torch.zeros(1, 3), 0.0), "radius"),
        ((x, x, torch.zeros(0, 3), 1.0), "data points"),
        ((x, x[:3], torch.zeros(1, 3), 1.0), "x_start"),
        ((x, x, torch.zeros(1, 3), 1.0, 0.0), "max_move"),
    ):
        with pytest.raises(TorchreconError) as e:
            hold_unseen(*args)
        assert word in str(e.value) and "\n" not in str(e.value)
    for bad in ({"unseen_hull": 0}, {"unseen_hull_at": "silhouette"}, {"unseen_hull_max_move": 0}):
        with pytest.raises(TorchreconError) as e:
            FullModelSettings(**bad)
        assert next(iter(bad)) in str(e.value) and "\n" not in str(e.value)
    assert FullModelSettings().unseen_hull is None  # opt-in
    assert FullModelSettings().unseen_hull_max_move is None


def _one_view_sphere():
    """A 32 px sphere turntable, the pair points of one view 1 mm inside its truth, and the
    settings of a loop with the consolidation step only."""
    st = synthetic_turntable("sphere", n_views=16, size=32)
    rig = SyntheticRig(width=32, height=32)
    g = trace_view(st.shape, rig, 1.5, 0.0)
    p, n = g.front_point[g.valid], g.front_normal[g.valid]
    pts = PairPoints(p - 1e-3 * n, n, torch.zeros(len(p), dtype=torch.int64), [(0, 8)], [1.5])
    base = dict(resolution=32, outer_iters=1, silhouette_step=False, refraction_step=False)
    return st, pts, base


@pytest.mark.slow
def test_the_pipeline_holds_the_unseen_half_of_a_sphere_on_its_hull():
    # a sphere's pair points of ONE view only, 1 mm inside the truth: consolidation moves the
    # seen half; with unseen_hull the far half of the model is the hull's, exactly, the seen
    # part the free run's, and the edge between the linear blend
    st, pts, base = _one_view_sphere()
    free = reconstruct_full(st.views, FullModelSettings(**base), points=pts)
    held = reconstruct_full(st.views, FullModelSettings(**base, unseen_hull=1.0), points=pts)
    x0 = torch.as_tensor(held.hull_mesh.vertices, dtype=torch.float64)
    xf = torch.as_tensor(free.model.vertices, dtype=torch.float64)
    xh = torch.as_tensor(held.model.vertices, dtype=torch.float64)
    r = held.hull.grid.voxel_size
    dist = torch.cdist(xf, pts.points.double()).min(1).values
    w = (2 - dist / r).clamp(0, 1)
    torch.testing.assert_close(xh, x0 + w[:, None] * (xf - x0), rtol=0, atol=1e-12)
    far, near = w == 0, w == 1
    assert int(far.sum()) > 0.3 * len(w) and int(near.sum()) > 0.2 * len(w)
    assert float((xf - x0)[far].norm(dim=-1).max()) > 0  # the free run moved the far half
    torch.testing.assert_close(xh[far], x0[far], rtol=0, atol=0)
    torch.testing.assert_close(xh[near], xf[near], rtol=0, atol=0)
    (rec,) = [s for s in held.stages if s["stage"] == "unseen"]
    assert rec["held"] == int((w < 1).sum()) and rec["held_fully"] == int(far.sum())
    assert rec["vertices"] == len(w)
    assert not any(s["stage"] == "unseen" for s in free.stages)
    assert held.mesh.is_watertight
    # held after the consolidation step instead: with no other step in the round, the same model
    each = reconstruct_full(
        st.views, FullModelSettings(**base, unseen_hull=1.0, unseen_hull_at="consolidation"),
        points=pts,
    )  # fmt: skip
    torch.testing.assert_close(
        torch.as_tensor(each.model.vertices, dtype=torch.float64), xh, rtol=0, atol=1e-12
    )
    assert each.history[0]["unseen_held"] == rec["held"]
    assert not any(s["stage"] == "unseen" for s in each.stages)


def test_the_pipeline_with_the_move_rules_holds_a_sphere_as_the_plain_hold():
    # the pair points of one view, 1 mm inside a sphere's truth (measured: 0.3-0.8 voxel inside
    # the hull); no held vertex moved more than a voxel, so the pipeline's path of both move
    # rules (the points' depth inside the hull, the gate) must give the plain hold's model; the
    # rules' own weights are tested in closed form above
    st, pts, base = _one_view_sphere()
    plain = reconstruct_full(st.views, FullModelSettings(**base, unseen_hull=1.0), points=pts)
    gated = reconstruct_full(
        st.views,
        FullModelSettings(
            **base, unseen_hull=1.0, unseen_hull_max_move=1.0, unseen_hull_move_depth=2.5
        ),
        points=pts,
    )  # fmt: skip
    torch.testing.assert_close(
        torch.as_tensor(gated.model.vertices), torch.as_tensor(plain.model.vertices),
        rtol=0, atol=0,
    )  # fmt: skip
    assert gated.mesh.is_watertight
    assert [s["stage"] for s in gated.stages] == ["hull", "consolidation", "unseen", "mesh"]


@pytest.mark.slow
def test_the_silhouettes_choose_the_holds_strength():
    # unseen_hull_check: the model is the free loop's plus 1, 1/2 or 0 of the hold's move back
    # to the hull, the one whose model misses the fewest silhouette pixels (counted again here)
    from torchrecon.fullmodel.silhouette import silhouette_mismatch

    st, pts, base = _one_view_sphere()
    free = reconstruct_full(st.views, FullModelSettings(**base), points=pts)
    plain = reconstruct_full(st.views, FullModelSettings(**base, unseen_hull=1.0), points=pts)
    checked = reconstruct_full(
        st.views, FullModelSettings(**base, unseen_hull=1.0, unseen_hull_check=True), points=pts
    )
    xf = torch.as_tensor(free.model.vertices, dtype=torch.float64)
    xh = torch.as_tensor(plain.model.vertices, dtype=torch.float64)
    faces = torch.as_tensor(free.model.faces, dtype=torch.int64)
    cams = st.views.cameras.to(dtype=torch.float64)
    counts = [
        int(silhouette_mismatch(xf + t * (xh - xf), faces, st.views.silhouettes, cams).sum())
        for t in (1.0, 0.5, 0.0)
    ]
    (rec,) = [s for s in checked.stages if s["stage"] == "unseen"]
    assert rec["hold_mismatch_px"] == dict(zip(("1.0", "0.5", "0.0"), counts, strict=True))
    best = counts.index(min(counts))
    assert rec["hold_strength"] == (1.0, 0.5, 0.0)[best]
    t = rec["hold_strength"]
    torch.testing.assert_close(
        torch.as_tensor(checked.model.vertices, dtype=torch.float64), xf + t * (xh - xf),
        rtol=0, atol=1e-12,
    )  # fmt: skip
    assert checked.mesh.is_watertight
    assert "hold_strength" not in next(s for s in plain.stages if s["stage"] == "unseen")
