"""Point consolidation: the energy's gradient (gradcheck), and on a sphere seen by six views the
hull's vertices pulled onto a noisy band of data points: closer to the true surface where there
is data, still complete (not collapsed, not worse) where there is none."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchrecon.errors import ShapeError, TorchreconError
from torchrecon.eval.mesh import surface_distance
from torchrecon.fullmodel.consolidate import (
    ConsolidateSettings,
    consolidate,
    consolidation_energy,
    data_weights,
    knn_graph,
    line_support,
)
from torchrecon.fullmodel.hull import VoxelGrid, visual_hull

from .test_hull import ring, sphere_silhouettes

R = 0.05


def test_energy_gradcheck():
    g = torch.Generator().manual_seed(0)
    x0 = torch.randn(12, 3, generator=g, dtype=torch.float64) * 0.01
    data = torch.randn(20, 3, generator=g, dtype=torch.float64) * 0.01
    idx, w, _ = data_weights(x0, data, 5, 0.02)
    nb = knn_graph(x0, 3)
    delta = (torch.randn(12, 3, generator=g, dtype=torch.float64) * 1e-3).requires_grad_()

    def f(d):
        return consolidation_energy(d, x0, data, idx, w, nb, 10.0, 1e-4)[0]

    assert torch.autograd.gradcheck(f, (delta,))
    # the weights are the slide's exp(-d^2 / (h / 4)^2), h = min(h_max, 4 d_n)
    d = (x0[:, None] - data[idx]).norm(dim=-1)
    h = torch.clamp(4 * d[:, -1], max=0.02)
    assert torch.allclose(w, torch.exp(-((4 * d / h[:, None]) ** 2)))


def test_knn_graph_excludes_self_and_is_nearest():
    p = torch.tensor([[0.0, 0, 0], [1, 0, 0], [3, 0, 0], [7, 0, 0]])
    assert knn_graph(p, 1).flatten().tolist() == [1, 0, 1, 2]
    with pytest.raises(ShapeError, match="more than k = 4"):
        knn_graph(p, 4)


@pytest.fixture(scope="module")
def sphere_case():
    import trimesh

    cams = ring(6, 64)
    sil = sphere_silhouettes(cams)
    grid = VoxelGrid.from_bounds((-0.08,) * 3, (0.08,) * 3, 40)
    mesh = visual_hull(sil, cams.K, cams.T_world_cam, grid).mesh()
    g = torch.Generator().manual_seed(0)
    p = torch.randn(4000, 3, generator=g, dtype=torch.float64)
    p = p / p.norm(dim=-1, keepdim=True)
    p = p[p[:, 2].abs() < 0.6] * R  # a band: no data on top and bottom
    p = p + 3e-4 * torch.randn(p.shape, generator=g, dtype=torch.float64)  # 0.3 mm noise
    return mesh, p, trimesh.creation.icosphere(5, R)


def test_sphere_consolidation(sphere_case):
    from scipy.spatial import cKDTree

    mesh, data, truth = sphere_case
    x0 = torch.tensor(np.asarray(mesh.vertices))
    normals = torch.tensor(np.asarray(mesh.vertex_normals))
    covered, cap = x0[:, 2].abs() < 0.5 * R, x0[:, 2].abs() > 0.8 * R

    def err(x, sel):
        return float(surface_distance(x[sel].numpy(), truth)[0].mean())

    res = consolidate(x0, data, normals=normals, error_fn=lambda x: err(x, covered))
    x = res.points
    start, end = err(x0, covered), err(x, covered)
    # measured: 0.71 mm -> 0.16 mm where there is data (the data's noise is 0.3 mm)
    assert end < 0.35 * start
    assert res.history[-1]["error"] == pytest.approx(end)
    assert res.converged and len(res.history) < 10
    # where there is no data the model stays as complete as it was
    assert err(x, cap) < err(x0, cap) + 1e-4
    assert float(x[cap][:, 2].abs().min()) > 0.95 * float(x0[cap][:, 2].abs().min())
    cap_truth = truth.vertices[np.abs(truth.vertices[:, 2]) > 0.85 * R]
    reach0 = cKDTree(x0.numpy()).query(cap_truth)[0].max()
    reach = cKDTree(x.numpy()).query(cap_truth)[0].max()
    assert reach < reach0 + 5e-4


def test_dtype_device_and_bad_input():
    g = torch.Generator().manual_seed(1)
    x0 = torch.randn(30, 3, generator=g) * 0.01
    data = torch.randn(40, 3, generator=g) * 0.01
    res = consolidate(x0, data, ConsolidateSettings(outer_iters=1, inner_iters=2))
    assert res.points.dtype == torch.float32 and res.points.device == x0.device
    assert set(res.history[0]) >= {"E", "E_data", "E_smooth", "max_step", "mean_h"}
    with pytest.raises(ShapeError, match="one floating dtype"):
        consolidate(x0, data.double())
    with pytest.raises(TorchreconError, match="found none"):
        consolidate(x0, data[:0])
    with pytest.raises(ShapeError, match="normals"):
        consolidate(x0, data, normals=torch.ones(29, 3))


def _plane_case():
    """Samples on the plane z = 0 (normals +z, a 41 x 41 grid of 1 mm spacing) and data on a
    patch below half of them (z = -8 mm, x < -5 mm), facing +z, plus a back-facing decoy sheet
    (z = -3 mm, normals -z) under every sample."""
    ax = torch.linspace(-0.02, 0.02, 41, dtype=torch.float64)
    gx, gy = torch.meshgrid(ax, ax, indexing="ij")
    x0 = torch.stack([gx.flatten(), gy.flatten(), torch.zeros(41 * 41, dtype=torch.float64)], -1)
    n = torch.zeros_like(x0)
    n[:, 2] = 1
    patch = x0[x0[:, 0] < -0.005] + torch.tensor([0.0, 0.0, -0.008], dtype=torch.float64)
    decoy = x0 + torch.tensor([0.0, 0.0, -0.003], dtype=torch.float64)
    data = torch.cat([patch, decoy])
    dn = torch.cat([n[: len(patch)], -n])
    return x0, n, data, dn, len(patch)


def test_line_support_finds_the_first_cluster_facing_the_sample():
    x0, n, data, dn, n_patch = _plane_case()
    ls = line_support(x0, n, data, 0.002, 0.02, 4, data_normals=dn, cos_min=0.0)
    over = x0[:, 0] < -0.007  # well inside the patch's shadow
    beside = x0[:, 0] > -0.003
    assert bool(ls.has[over].all()) and not bool(ls.has[beside].any())
    # the cluster found is the patch (8 mm down), not the back-facing decoy (3 mm down)
    assert float((ls.depth[over] - 0.008).abs().max()) <= 0.002
    assert bool((ls.idx[ls.mask] < n_patch).all())
    # without data normals the decoy is the first cluster under every sample
    ls2 = line_support(x0, n, data, 0.002, 0.02, 4)
    assert bool(ls2.has.all()) and float((ls2.depth - 0.003).abs().max()) <= 0.002
    # memory bounded by chunks: the same answer in small chunks
    ls3 = line_support(x0, n, data, 0.002, 0.02, 4, data_normals=dn, chunk_queries=5000)
    assert torch.equal(ls3.has, ls.has) and torch.equal(ls3.idx, ls.idx)


def test_line_support_moves_only_samples_with_evidence():
    """The line support pulls the samples over the patch down to it and leaves the others
    (held by the smoothness) near their place; the slide's ball support pulls those beside the
    patch too."""
    x0, n, data, dn, n_patch = _plane_case()
    data, dn = data[:n_patch], dn[:n_patch]
    s = ConsolidateSettings(h_max=0.03, line_radius=0.002, outer_iters=6)
    line = consolidate(x0, data, s, normals=n, data_normals=dn).points
    ball = consolidate(x0, data, s.replace(support="ball"), normals=n).points
    over, far, farther = x0[:, 0] < -0.008, x0[:, 0] > 0.004, x0[:, 0] > 0.01
    assert float((line[over, 2] + 0.008).abs().median()) < 5e-4
    # 9 mm and more from the patch's edge the smoothness drags a few samples (measured: at most
    # 0.34 mm, median 1e-10 mm); 15 mm and more, nothing (3e-6 m); the ball support moves
    # them a median 5.1 mm and 2.1 mm
    assert float(line[far, 2].abs().max()) < 1e-3 and float(line[far, 2].abs().median()) < 1e-5
    assert float(line[farther, 2].abs().max()) < 1e-4
    assert float(ball[far, 2].abs().median()) > 2e-3
    assert float(ball[farther, 2].abs().median()) > 1e-3


def test_line_radius_is_capped_for_scattered_data():
    """Ten scattered data points: the default line radius (1.5 x their distance to the 4th
    nearest) would reach far past the points; capped at ``line_radius_max`` sample spacings, a
    sample farther than the cap from every data point gets no support."""
    g = torch.linspace(-0.03, 0.03, 61, dtype=torch.float64)
    X, Y = torch.meshgrid(g, g, indexing="ij")
    x0 = torch.stack([X.flatten(), Y.flatten(), torch.zeros(X.numel(), dtype=X.dtype)], -1)
    n = torch.zeros_like(x0)
    n[:, 2] = 1.0
    gen = torch.Generator().manual_seed(0)
    data = torch.zeros(10, 3, dtype=torch.float64)
    data[:, :2] = (torch.rand(10, 2, generator=gen, dtype=torch.float64) - 0.5) * 0.05
    data[:, 2] = -0.004
    dn = torch.zeros_like(data)
    dn[:, 2] = 1.0
    s = ConsolidateSettings(h_max=0.03, outer_iters=1, inner_iters=2, line_min_points=1)
    near = torch.cdist(x0[:, :2], data[:, :2]).min(1).values  # (J,) in the plane
    capped = consolidate(x0, data, s, normals=n, data_normals=dn).supported
    loose = consolidate(
        x0, data, s.replace(line_radius_max=1e3), normals=n, data_normals=dn
    ).supported
    cap = s.line_radius_max * 1e-3  # the samples' spacing is 1 mm
    assert bool(capped.any())
    assert float(near[capped].max()) <= cap + 1e-9
    assert float(near[loose].max()) > 1.5 * cap  # the check can fail


def _sample_grid():
    """Samples on the plane z = 0 (21 x 21, 1 mm spacing) and their normals +z."""
    ax = torch.linspace(-0.01, 0.01, 21, dtype=torch.float64)
    gx, gy = torch.meshgrid(ax, ax, indexing="ij")
    x0 = torch.stack([gx.flatten(), gy.flatten(), torch.zeros(gx.numel(), dtype=torch.float64)], -1)
    n = torch.zeros_like(x0)
    n[:, 2] = 1
    return x0, n


def _noisy_sheet(sigma: float, seed: int = 0):
    """Samples on the plane z = 0 (normals +z, 21 x 21, 1 mm spacing) over a data sheet at
    z = -4 mm (normals +z, 0.25 mm spacing) with Gaussian noise of ``sigma`` along z."""
    g = torch.Generator().manual_seed(seed)
    x0, n = _sample_grid()
    ad = torch.arange(-0.012, 0.012 + 1e-9, 0.00025, dtype=torch.float64)
    dx, dy = torch.meshgrid(ad, ad, indexing="ij")
    z = -0.004 + sigma * torch.randn(dx.numel(), generator=g, dtype=torch.float64)
    data = torch.stack([dx.flatten(), dy.flatten(), z], -1)
    dn = torch.zeros_like(data)
    dn[:, 2] = 1
    return x0, n, data, dn


def test_line_recentre_takes_the_noise_tail_bias_out():
    """The first dense step's ball holds the noisy sheet's outermost points: the samples'
    clusters lie about sigma above the sheet; looked up again around their median depth they
    straddle it. On the exact sheet both find the sheet."""
    sigma = 0.0003
    x0, n, data, dn = _noisy_sheet(sigma)
    for m, low, high in ((0, 0.5 * sigma, 2.5 * sigma), (3, -0.15 * sigma, 0.15 * sigma)):
        ls = line_support(x0, n, data, 0.002, 0.01, 4, data_normals=dn, recentre=m)
        assert bool(ls.has.all())
        z = torch.where(ls.mask, data[ls.idx][..., 2], torch.full_like(ls.mask, float("nan"),
                                                                      dtype=data.dtype))  # fmt: skip
        above = (
            float(z.nanmedian(-1).values.median()) + 0.004
        )  # the clusters' height over the sheet
        assert low < above < high, (m, above / sigma)
    x0e, ne, exact, dne = _noisy_sheet(0.0)
    for m in (0, 3):
        ls = line_support(x0e, ne, exact, 0.002, 0.01, 4, data_normals=dne, recentre=m)
        assert bool(ls.mask.any(-1).all())
        torch.testing.assert_close(
            exact[ls.idx][..., 2][ls.mask], torch.full((int(ls.mask.sum()),), -0.004,
                                                      dtype=torch.float64), rtol=0, atol=1e-12
        )  # fmt: skip
        assert float((ls.depth - 0.004).abs().max()) <= 0.001 + 1e-12


def test_consolidation_with_recentre_lands_on_the_noisy_sheet():
    sigma = 0.0003
    x0, n, data, dn = _noisy_sheet(sigma, seed=1)
    s = ConsolidateSettings(h_max=0.02, line_radius=0.002, outer_iters=4)
    off = {}
    for m in (0, 3):
        p = consolidate(x0, data, s.replace(line_recentre=m), normals=n, data_normals=dn).points
        off[m] = float((p[:, 2] + 0.004).median())  # + above the sheet
    # measured: +0.33 mm (1.1 sigma) without, +0.03 mm with; the clusters 1.19 and 0.05 sigma
    assert off[0] > 0.5 * sigma and abs(off[3]) < 0.2 * sigma, off
    x0e, ne, exact, dne = _noisy_sheet(0.0)
    for m in (0, 3):
        p = consolidate(x0e, exact, s.replace(line_recentre=m), normals=ne, data_normals=dne)
        assert float((p.points[:, 2] + 0.004).abs().max()) < 1e-5


@pytest.mark.parametrize(
    "field, bad, default",
    [("line_recentre", v, 0) for v in (-1, 11, "twice")]
    + [("line_radius_min", v, 2.0) for v in (0, -1, 21, "wide")],
)
def test_a_bad_line_setting_is_one_clear_line(field, bad, default):
    from torchrecon.fullmodel.pipeline import FullModelSettings

    with pytest.raises(TorchreconError) as e:
        FullModelSettings.from_dict({"consolidate": {field: bad}}, "run.yaml")
    msg = str(e.value)
    assert field in msg and "run.yaml" in msg and "\n" not in msg
    assert getattr(ConsolidateSettings(), field) == default


def _sparse_noisy_sheet(sigma: float, seed: int = 0):
    """Samples on z = 0 (normals +z, 21 x 21, 1 mm spacing) over 900 data points spread uniformly
    over a 30 x 30 mm sheet at z = -4 mm (about one per 1 mm^2, as sparse as the pairs' points
    against the 256 px models' vertices) with Gaussian noise of ``sigma`` along z."""
    g = torch.Generator().manual_seed(seed)
    x0, n = _sample_grid()
    xy = (torch.rand(900, 2, generator=g, dtype=torch.float64) - 0.5) * 0.03
    z = -0.004 + sigma * torch.randn(900, generator=g, dtype=torch.float64)
    data = torch.cat([xy, z[:, None]], -1)
    dn = torch.zeros_like(data)
    dn[:, 2] = 1
    return x0, n, data, dn


def test_a_wider_line_radius_averages_the_noise_down():
    """Each sample's pull is a weighted median of its cluster: with the cylinder at 4 sample
    spacings (line_radius_min) and up to 64 points, the noisy sheet's consolidated samples
    spread less about it than with the default 2 spacings and 16 points; on the exact sheet
    both land on it."""
    sigma = 0.0003
    s = ConsolidateSettings(h_max=0.02, outer_iters=4, line_recentre=3)
    wide = s.replace(line_radius_min=4.0, n_data=64)
    rms = {}
    for seed in (0, 1):
        x0, n, data, dn = _sparse_noisy_sheet(sigma, seed)
        for tag, st in (("default", s), ("wide", wide)):
            p = consolidate(x0, data, st, normals=n, data_normals=dn).points
            e = p[:, 2] + 0.004
            rms[tag, seed] = float(e.square().mean().sqrt())
    for seed in (0, 1):
        # measured: 0.38 -> 0.20 sigma (seed 0), 0.38 -> 0.18 sigma (seed 1); the radius alone
        # 0.33 and 0.32, the 64 points alone 0.38 and 0.37
        assert rms["wide", seed] < 0.75 * rms["default", seed], rms
    x0e, ne, exact, dne = _sparse_noisy_sheet(0.0)
    for st in (s, wide):
        p = consolidate(x0e, exact, st, normals=ne, data_normals=dne).points
        assert float((p[:, 2] + 0.004).abs().max()) < 1e-5
