"""The hull's depth maps (the surface stage's start): against a ray-sphere closed form, and the
start of a pair on a carved sphere."""

from __future__ import annotations

import pytest
import torch

from tests.fullmodel.synthetic import synthetic_turntable
from torchrecon.errors import ShapeError
from torchrecon.fullmodel import VoxelGrid, visual_hull
from torchrecon.fullmodel.hull import VisualHull, hull_depth
from torchrecon.fullmodel.pairs import hull_start_depths, select_pairs
from torchrecon.fullmodel.pipeline import auto_grid
from torchrecon.geometry.cameras import PinholeCamera

R = 0.04


def _ball_hull(dtype: torch.dtype, centre=(0.005, -0.003, 0.002)) -> VisualHull:
    """A soft ball occupancy whose 0.5 level is the sphere of radius R (linear across a voxel)."""
    grid = VoxelGrid.from_bounds((-0.06,) * 3, (0.06,) * 3, 40)
    c = torch.tensor(centre, dtype=dtype)
    n = grid.shape[0] * grid.shape[1] * grid.shape[2]
    x = grid.centers(torch.arange(n), dtype=dtype).reshape(*grid.shape, 3)
    occ = (0.5 - ((x - c).norm(dim=-1) - R) / grid.voxel_size).clamp(0.0, 1.0)
    return VisualHull(occ, grid, torch.ones(1, dtype=dtype))


def _camera(dtype: torch.dtype, size: int = 40) -> PinholeCamera:
    eye = torch.tensor([[0.1, -0.05, -0.3]], dtype=dtype)
    return PinholeCamera.looking_at(eye, torch.zeros(1, 3, dtype=dtype), size, size, 0.5)


def _sphere_depth(cam: PinholeCamera, centre: torch.Tensor):
    """The closed form: camera-z depth of the first ray-sphere hit, and the chord's half length."""
    uv = cam.pixel_grid().reshape(1, -1, 2)
    d = cam.pixels_to_camera_directions(uv)[0] @ cam.T_world_cam[0, :3, :3].T  # z = 1 units
    oc = cam.T_world_cam[0, :3, 3] - centre
    a = (d * d).sum(-1)
    b = (d * oc).sum(-1)
    disc = b * b - a * ((oc * oc).sum() - R * R)
    t = (-b - disc.clamp_min(0).sqrt()) / a
    half_chord = disc.clamp_min(0).sqrt() / a.sqrt()
    H, W = cam.height, cam.width
    return t.reshape(H, W), (disc > 0).reshape(H, W), half_chord.reshape(H, W)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_hull_depth_meets_the_sphere_closed_form(dtype):
    hull = _ball_hull(dtype)
    cam = _camera(dtype)
    depth, hit = hull_depth(hull, cam)
    assert depth.dtype == dtype and depth.shape == (40, 40)
    t, ok, half = _sphere_depth(cam, torch.tensor((0.005, -0.003, 0.002), dtype=dtype))
    vs = hull.grid.voxel_size
    clear = ok & (half > 2 * vs)  # rays that cross more than 4 voxels of the ball
    assert int(clear.sum()) > 200
    assert bool(hit[clear].all())
    assert not bool(hit[~ok].any())
    c = torch.tensor((0.005, -0.003, 0.002), dtype=dtype)
    p = cam.unproject(cam.pixel_grid()[clear][None], depth[clear][None])[0]
    off = ((p - c).norm(dim=-1) - R).abs() / vs  # distance to the sphere, in voxels
    # linear interpolation of a trilinear field across the level: a small share of a voxel
    assert float(off.median()) < 0.05 and float(off.max()) < 0.15, (off.median(), off.max())
    err = (depth[clear] - t[clear]).abs() / vs  # along the ray: larger at grazing incidence
    assert float(err.median()) < 0.1, float(err.median())


def test_hull_depth_chunks_and_mask():
    hull = _ball_hull(torch.float64)
    cam = _camera(torch.float64)
    full, hit = hull_depth(hull, cam)
    mask = torch.zeros(40, 40, dtype=torch.bool)
    mask[10:30, 5:25] = True
    part, hit_p = hull_depth(hull, cam, mask, chunk_samples=500)
    assert torch.allclose(part[mask], full[mask], atol=1e-12)
    assert bool((hit_p[mask] == hit[mask]).all()) and not bool(hit_p[~mask].any())
    assert bool((part[~mask] == 0).all())
    with pytest.raises(ShapeError, match="mask"):
        hull_depth(hull, cam, torch.ones(3, 3, dtype=torch.bool))


def test_hull_start_of_a_pair_on_a_carved_sphere():
    st = synthetic_turntable("sphere", n_views=12, size=24)
    v = st.views
    grid = auto_grid(v, 24)
    hull = visual_hull(v.silhouettes, v.K, v.T_world_cam, grid)
    corr = v.correspondences
    (a, b), *_ = select_pairs([float(c.turntable_angle) for c in corr], 1)
    D, share = hull_start_depths(hull, [corr[a], corr[b]])
    assert D.shape == (2, 24, 24) and bool(torch.isfinite(D).all())
    assert share > 0.9
    verts = torch.as_tensor(st.mesh.vertices.copy(), dtype=D.dtype)
    centre = verts.mean(0)
    R0 = float((verts - centre).norm(dim=-1).mean())
    axis = corr[a].camera.T_world_cam[0, :3, 2]
    z_in_a = []
    for k, view in enumerate((corr[a], corr[b])):
        m = view.valid
        uv = view.camera.pixel_grid()[m]
        p = view.camera.unproject(uv[None], D[k][m][None])[0]
        r = (p - centre).norm(dim=-1)
        # the hull contains the sphere up to the pixels' quantisation: its front lies on or
        # just outside the sphere, within about one voxel
        dr = r - R0
        assert float(dr.median()) > -0.25 * grid.voxel_size
        assert float(dr.abs().median()) < 1.0 * grid.voxel_size, float(dr.abs().median())
        z_in_a.append(float(((p - centre) @ axis).median()))
    # the back view's map is the object's back: behind the centre seen from the front camera
    assert z_in_a[0] < -0.5 * R0 and z_in_a[1] > 0.5 * R0, z_in_a
