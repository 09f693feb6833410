"""The silhouette step's scale chosen per vertex from the views where it lies on the rim."""

from __future__ import annotations

import math

import pytest
import torch

from tests.fullmodel.synthetic import synthetic_turntable
from tests.fullmodel.test_pipeline import _ideal_points
from torchrecon.eval import mesh_errors
from torchrecon.fullmodel.pairs import PairPoints
from torchrecon.fullmodel.pipeline import FullModelSettings, per_vertex_scales, reconstruct_full


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_each_vertex_takes_the_scale_of_the_views_whose_rim_it_is(dtype):
    # two far cameras on +x and +y; vertices of the unit sphere: (0, 1, 0) lies on the rim of
    # the +x view only, (1, 0, 0) on the +y view's only, the diagonal on neither
    s = 1 / math.sqrt(2)
    x = torch.tensor([[0, 1, 0], [1, 0, 0], [s, s, 0], [0, 0, 1]], dtype=dtype)
    centres = torch.tensor([[100.0, 0, 0], [0, 100.0, 0]], dtype=torch.float64)
    # scale 0.0 disagrees with 10 pixels of the +x view, scale 1.0 with 10 of the +y view
    mismatch = torch.tensor([[10, 0], [0, 10]])
    t = per_vertex_scales(x, x, centres, mismatch, [0.0, 1.0], default=1, rim_cos=0.25)
    assert t.dtype == dtype and t.shape == (4,)
    assert t[0] == 1.0  # the +x view's rim: its fewest mismatches at 1.0
    assert t[1] == 0.0  # the +y view's rim: at 0.0
    assert t[2] == 1.0  # on no view's rim: the default (the best single scale)
    assert t[3] == 0.0  # on both rims: 10 either way, the first scale
    # chunks give the same answer as one piece (bounded memory)
    g = torch.Generator().manual_seed(0)
    big = torch.nn.functional.normalize(torch.randn(40000, 3, generator=g, dtype=dtype), dim=-1)
    tb = per_vertex_scales(big, big, centres, mismatch, [0.0, 1.0], default=1)
    r = torch.nn.functional.normalize(big[:, None] - centres.to(dtype)[None], dim=-1)
    rim = (r * big[:, None]).sum(-1).abs() < 0.25
    want = torch.where(rim[:, 0] & ~rim[:, 1], 1.0, torch.where(rim[:, 1], 0.0, 1.0)).to(dtype)
    assert torch.equal(tb, want)


def test_the_per_vertex_choice_never_explains_the_silhouettes_worse():
    st = synthetic_turntable("sphere", n_views=16, size=32)
    pts = _ideal_points(st, 32)
    pts = PairPoints(pts.points, pts.normals, pts.pair, [(0, 8)], [1.5])
    s = FullModelSettings(
        resolution=32, outer_iters=1, refraction_step=False, silhouette_per_vertex=True
    )
    res = reconstruct_full(
        st.views, s, points=pts,
        error_fn=lambda m: mesh_errors(m, st.mesh, n_samples=10000).as_dict(),
    )  # fmt: skip
    h = res.history[0]
    single = min(h["silhouette_mismatch_px"].values())
    assert "silhouette_per_vertex_px" in h
    if h["silhouette_scale"] == "per vertex":
        assert h["silhouette_per_vertex_px"] < single
    else:
        assert h["silhouette_per_vertex_px"] >= single
    by = {r["stage"]: r["errors"]["chamfer_mm"] for r in res.stages if "errors" in r}
    assert by["mesh"] <= 0.6 * by["hull"], by  # as the single scale's control test
    assert res.mesh.is_watertight
