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
