"""The mesh step on a folded model: the moved hull mesh folds where it was pushed into a
concavity, and the final mesh must follow the points, not the folded mesh's normals."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tests.op_testing import DEVICE_PARAMS, DTYPE_PARAMS
from torchrecon.fullmodel.hull import VisualHull, VoxelGrid
from torchrecon.fullmodel.mesh import MeshSettings, final_mesh, pca_normals
from torchrecon.fullmodel.refraction import vertex_normals


@pytest.mark.parametrize("device", DEVICE_PARAMS)
@pytest.mark.parametrize("dtype", DTYPE_PARAMS)
def test_pca_normals_of_a_plane_and_a_sphere(device, dtype):
    g = torch.Generator().manual_seed(0)
    # a tilted plane: every normal is the plane's, with the reference's sign
    uv = torch.rand(400, 2, generator=g, dtype=torch.float64) - 0.5
    a = torch.tensor([1.0, 0.0, 0.3], dtype=torch.float64)
    b = torch.tensor([0.0, 1.0, -0.2], dtype=torch.float64)
    nrm = torch.linalg.cross(a, b)
    nrm = nrm / nrm.norm()
    p = uv[:, :1] * a + uv[:, 1:] * b
    ref = torch.where(torch.rand(400, 1, generator=g) < 0.5, -1.0, 1.0).to(torch.float64) * nrm
    ref = ref + 0.5 * torch.randn(400, 3, generator=g, dtype=torch.float64) * 0.1
    n = pca_normals(p.to(device, dtype), ref.to(device, dtype), k=12)
    assert n.dtype == dtype and n.device.type == torch.device(device).type
    n = n.double().cpu()
    want = torch.sign((ref * nrm).sum(-1, keepdim=True)) * nrm
    tol = 1e-5 if dtype == torch.float32 else 1e-10
    assert float((n - want).abs().max()) < tol
    # a sphere with outward references: within the sampling's angle of the radial direction
    q = torch.randn(2000, 3, generator=g, dtype=torch.float64)
    q = 0.05 * q / q.norm(dim=-1, keepdim=True)
    n = pca_normals(q, q, k=24)
    radial = q / q.norm(dim=-1, keepdim=True)
    assert float((n * radial).sum(-1).min()) > math.cos(math.radians(10))


def _chamfer_mm(mesh, truth_pts, n=100000) -> float:
    """Mean of both directions' nearest distances between ``n`` samples of ``mesh`` and the
    truth's dense samples (mm; the samples' spacing, about 0.5 mm, adds a little to both)."""
    import trimesh
    from scipy.spatial import cKDTree

    s, _ = trimesh.sample.sample_surface(mesh, n, seed=0)
    d1, _ = cKDTree(truth_pts).query(s)
    d2, _ = cKDTree(s).query(truth_pts)
    return 1e3 * 0.5 * (d1.mean() + d2.mean())


@pytest.fixture(scope="module")
def folded_saddle():
    """A saddle-like slab (2 cm thick, each face concave along one direction), its convex hull
    as the visual hull (which sees neither hollow) on a 40^3 grid, and the hull mesh with each
    vertex moved along its inward normal onto the truth: the start model pushed into the
    hollows, folded where neighbours land far apart, as the loop leaves it."""
    import trimesh

    from torchrecon.sim.shapes import saddle

    truth = saddle(pitch=3e-3).to_trimesh()
    lo, hi = truth.bounds
    grid = VoxelGrid.from_bounds((lo - 0.01).tolist(), (hi + 0.01).tolist(), 40)
    c = grid.centers(torch.arange(grid.n_voxels), dtype=torch.float64).numpy()
    occ = truth.convex_hull.contains(c).reshape(grid.shape).astype(np.float64)
    hull = VisualHull(torch.from_numpy(occ), grid, torch.ones(1, dtype=torch.float64))
    hm = hull.mesh()
    v0 = torch.as_tensor(hm.vertices)
    f = torch.as_tensor(hm.faces)
    n0 = vertex_normals(v0, f)
    loc, ray, _ = truth.ray.intersects_location(hm.vertices, -n0.numpy(), multiple_hits=False)
    x = v0.clone()
    x[torch.as_tensor(ray)] = torch.as_tensor(loc)
    model = trimesh.Trimesh(x.numpy(), hm.faces, process=False)
    flipped = float(((model.face_normals * hm.face_normals).sum(1) < 0).mean())
    pts, _ = trimesh.sample.sample_surface(truth, 100000, seed=1)
    return x, f, n0, hull, pts, flipped


def test_mesh_step_keeps_a_folded_saddle(folded_saddle):
    x, f, n0, hull, truth_pts, flipped = folded_saddle
    assert flipped > 0.1  # the model really is folded (19 % of its faces turned over)
    n = vertex_normals(x, f)  # the folded mesh's own normals, as the pipeline has them
    mesh, rec = final_mesh(x, n, hull, orient=n0)
    assert rec["normals"] == "pca" and mesh.is_watertight and mesh.volume > 0
    old, _ = final_mesh(x, n, hull, MeshSettings(normals="given"))
    e_new, e_old = _chamfer_mm(mesh, truth_pts), _chamfer_mm(old, truth_pts)
    # the folded normals close sheets over the hollows (2.7 mm); the points' tangent planes
    # oriented by the start's normals follow the slab (1.0 mm; the grid's voxel is 2.9 mm)
    assert e_new < 1.2, (e_new, e_old)
    assert e_new < 0.45 * e_old, (e_new, e_old)


def test_mesh_step_orient_defaults_to_the_given_normals(folded_saddle):
    x, f, n0, hull, truth_pts, _ = folded_saddle
    # with good normals given and no reference, pca orients by them: the same good mesh
    a, _ = final_mesh(x, n0, hull)
    b, _ = final_mesh(x, vertex_normals(x, f), hull, orient=n0)
    assert abs(_chamfer_mm(a, truth_pts) - _chamfer_mm(b, truth_pts)) < 1e-9
