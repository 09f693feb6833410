"""The pipeline: the surface stage's pairs as oriented points, and the whole loop on a concave
shape (the final mesh watertight and nearer the truth than the hull)."""

from __future__ import annotations

import math

import pytest
import torch

from tests.fullmodel.synthetic import SHAPES, synthetic_turntable
from torchrecon.errors import TorchreconError
from torchrecon.eval import mesh_errors
from torchrecon.fullmodel.pairs import PairPoints, PairSettings, pair_point_clouds
from torchrecon.fullmodel.pipeline import FullModelSettings, reconstruct_full
from torchrecon.surface.synthetic import SyntheticRig, trace_view, view_correspondences


@pytest.mark.slow
def test_pair_points_of_a_sphere():
    R = 0.05
    rig = SyntheticRig(width=24, height=24)
    sh = SHAPES["sphere"](R)
    corr = [view_correspondences(trace_view(sh, rig, 1.5, a), rig) for a in (0.0, math.pi)]
    pts = pair_point_clouds(corr + [None], PairSettings(max_residual=None))
    assert pts.pairs == [(0, 1)]
    r = pts.points.norm(dim=-1)
    # the surface stage's accuracy at 24 x 24 (about 2 mm at 48 x 48, docs/fullmodel.md)
    assert float((r - R).abs().median()) < 4e-3
    radial = (pts.normals * pts.points / r[:, None]).sum(-1)
    assert float(radial.median()) > 0.95  # outward, facing the cameras
    assert pts.stats[0]["points"] == pts.points.shape[0]


def test_pairs_need_opposite_views():
    rig = SyntheticRig(width=8, height=8)
    g = trace_view(SHAPES["sphere"](), rig, 1.5, 0.0)
    with pytest.raises(TorchreconError, match="180 degrees apart"):
        pair_point_clouds([view_correspondences(g, rig), None])


@pytest.fixture(scope="module")
def bowl():
    return synthetic_turntable("bowl", n_views=24, size=48)


def _ideal_points(st, size):
    rig = SyntheticRig(width=size, height=size)
    P, N = [], []
    for a in (0.0, math.pi):
        g = trace_view(st.shape, rig, 1.5, a)
        P.append(g.front_point[g.valid])
        N.append(g.front_normal[g.valid])
    P, N = torch.cat(P), torch.cat(N)
    return PairPoints(P, N, torch.zeros(len(P), dtype=torch.int64), [(0, 12)], [1.5])


@pytest.mark.slow
def test_the_loop_beats_the_hull_on_a_bowl(bowl):
    s = FullModelSettings(resolution=48, outer_iters=1, refraction_step=False)

    def err(m):
        return mesh_errors(m, bowl.mesh, n_samples=10000).as_dict()

    res = reconstruct_full(bowl.views, s, error_fn=err, points=_ideal_points(bowl, 48))
    by = {r["stage"]: r for r in res.stages}
    assert [r["stage"] for r in res.stages] == ["hull", "consolidation", "silhouette", "mesh"]
    assert res.mesh.is_watertight and res.mesh.volume > 0
    hull, final = by["hull"]["errors"]["chamfer_mm"], by["mesh"]["errors"]["chamfer_mm"]
    # the bowl's hollow, filled by the hull, is pulled in toward the inner surface (measured
    # here 1.95 mm against the hull's 3.61 mm, 54 %, with the implicit mesh; docs/fullmodel.md)
    assert final < 0.6 * hull, (hull, final)
    assert len(res.history) == 1 and "errors" in res.history[0]


def test_the_loop_is_no_worse_than_the_hull_on_a_sphere():
    """The convex control: where the hull is already right, the loop must not make it worse
    (the consolidation's earlier ball support took a sphere's 0.40 mm to 2.44 mm)."""
    st = synthetic_turntable("sphere", n_views=16, size=32)
    s = FullModelSettings(resolution=32, outer_iters=1, refraction_step=False)

    def err(m):
        return mesh_errors(m, st.mesh, n_samples=10000).as_dict()

    pts = _ideal_points(st, 32)
    pts = PairPoints(pts.points, pts.normals, pts.pair, [(0, 8)], [1.5])
    res = reconstruct_full(st.views, s, error_fn=err, points=pts)
    by = {r["stage"]: r["errors"]["chamfer_mm"] for r in res.stages if "errors" in r}
    # measured: hull 0.84 mm, consolidation 0.57, silhouette 0.33, final mesh 0.31 (37 %)
    assert by["consolidation"] < by["hull"]
    assert by["mesh"] <= 0.6 * by["hull"], by
    assert res.mesh.is_watertight
    # every stage carries its process CPU time beside its wall time (for timing reports)
    assert [r["stage"] for r in res.stages] == ["hull", "consolidation", "silhouette", "mesh"]
    assert all(r["cpu_seconds"] >= 0 and r["seconds"] >= 0 for r in res.stages)
    assert sum(r["cpu_seconds"] for r in res.stages) > 0
    # the silhouette step's move was kept at the scale whose model explains the masks best
    h = res.history[0]
    counts = h["silhouette_mismatch_px"]
    assert counts[str(h["silhouette_scale"])] == min(counts.values())
