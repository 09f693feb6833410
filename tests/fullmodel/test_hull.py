"""The visual hull: exactness of the coarse-to-fine carve, the hull of a sphere within a bound
derived from the views and the voxel size, the hull of concave shapes as a superset that fills
the concavity, the mesh, and every bad input as a one-line error."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchrecon.errors import ShapeError, TorchreconError
from torchrecon.eval.mesh import mesh_errors
from torchrecon.fullmodel.hull import (
    VoxelGrid,
    _view_values,
    carve,
    hull_mesh,
    reprojection_iou,
    visual_hull,
)
from torchrecon.geometry.cameras import PinholeCamera

R = 0.05  # sphere radius (m)
D = 0.2  # camera distance from the turntable axis (m)
FOV = math.radians(35.0)


def ring(V: int, size: int, dist: float = D, dtype=torch.float64, device="cpu") -> PinholeCamera:
    """``V`` cameras equally spaced on a horizontal circle, looking at the origin (z up)."""
    a = torch.arange(V, dtype=torch.float64) * 2 * math.pi / V
    eye = torch.stack([dist * torch.cos(a), dist * torch.sin(a), torch.zeros_like(a)], dim=-1)
    cams = PinholeCamera.looking_at(eye, torch.zeros_like(eye), size, size, FOV)
    return cams.to(device=device, dtype=dtype)


def _rays(cams: PinholeCamera) -> tuple[torch.Tensor, torch.Tensor]:
    o, d = cams.pixel_rays()
    return o[..., 0, :], d[..., 0, :]


def sphere_silhouettes(cams: PinholeCamera, radius: float = R, centre=(0.0, 0.0, 0.0)):
    """``(V, H, W)`` bool: pixels whose centre ray meets the sphere (exact)."""
    o, d = _rays(cams)
    o = o - torch.tensor(centre, dtype=o.dtype, device=o.device)
    b = (o * d).sum(-1)
    c = (o * o).sum(-1) - radius**2
    return (b * b - c > 0) & (b < 0)


def sdf_torus(p: torch.Tensor, major: float = 0.04, minor: float = 0.015) -> torch.Tensor:
    q = torch.stack([p[..., :2].norm(dim=-1) - major, p[..., 2]], dim=-1)
    return q.norm(dim=-1) - minor


def sdf_bowl(p: torch.Tensor, radius: float = 0.05, wall: float = 0.006) -> torch.Tensor:
    """The lower half (z < 0) of a spherical shell: a bowl open at the top."""
    return torch.maximum((p.norm(dim=-1) - radius).abs() - wall, p[..., 2])


def traced_silhouettes(cams: PinholeCamera, sdf, steps: int = 160) -> torch.Tensor:
    """``(V, H, W)`` bool by sphere tracing the signed distance ``sdf`` along each pixel ray."""
    o, d = _rays(cams)
    t = torch.full(o.shape[:-1], D - 0.08, dtype=o.dtype, device=o.device)
    for _ in range(steps):
        t = t + sdf(o + t[..., None] * d).clamp(min=0.0)
    return sdf(o + t[..., None] * d) < 1e-5


def dense_carve(sil, cams, grid, sampling):
    """Reference: every voxel centre looked up in every view."""
    idx = torch.arange(grid.n_voxels)
    centres = grid.centers(idx, dtype=cams.dtype)
    P = cams.projection_matrices()
    value = torch.ones(grid.n_voxels, dtype=cams.dtype)
    for v in range(sil.shape[0]):
        val = _view_values(
            centres,
            P[v],
            sil[v].to(cams.dtype),
            sil[v].flatten(),
            cams.width,
            cams.height,
            sampling,
        )
        value = torch.minimum(value, val)
    return value.view(grid.shape)


@pytest.fixture(scope="module")
def sphere36():
    cams = ring(36, 96)
    sil = sphere_silhouettes(cams)
    grid = VoxelGrid.from_bounds((-0.07,) * 3, (0.07,) * 3, 56)
    return cams, sil, grid


# ------------------------------------------------------------------------------- grid
class TestVoxelGrid:
    def test_from_bounds_and_centres(self):
        g = VoxelGrid.from_bounds((0.0, 0.0, 0.0), (0.2, 0.1, 0.05), 8)
        assert g.voxel_size == pytest.approx(0.025)
        assert g.shape == (8, 4, 2)
        assert g.n_voxels == 64
        assert g.bounds[1] == pytest.approx((0.2, 0.1, 0.05))
        c = g.centers(torch.tensor([0, 63]))
        torch.testing.assert_close(c[0], torch.tensor([0.0125, 0.0125, 0.0125]))
        torch.testing.assert_close(c[1], torch.tensor([0.1875, 0.0875, 0.0375]))
        torch.testing.assert_close(g.index_to_world(torch.tensor([[7.0, 3.0, 1.0]])), c[1:])

    @pytest.mark.parametrize(
        "kwargs, err",
        [
            ({"origin": (0, 0, 0), "voxel_size": 0.0, "shape": (2, 2, 2)}, TorchreconError),
            ({"origin": (0, 0, 0), "voxel_size": -1.0, "shape": (2, 2, 2)}, TorchreconError),
            ({"origin": (0, 0, 0), "voxel_size": 0.1, "shape": (2, 0, 2)}, ShapeError),
            ({"origin": (0, 0), "voxel_size": 0.1, "shape": (2, 2, 2)}, ShapeError),
            ({"origin": (0, math.nan, 0), "voxel_size": 0.1, "shape": (2, 2, 2)}, ShapeError),
        ],
    )
    def test_bad_grid(self, kwargs, err):
        with pytest.raises(err, match="VoxelGrid"):
            VoxelGrid(**kwargs)

    def test_bad_bounds(self):
        with pytest.raises(TorchreconError, match="hi > lo"):
            VoxelGrid.from_bounds((0, 0, 0), (1, 0, 1), 4)
        with pytest.raises(TorchreconError, match="resolution"):
            VoxelGrid.from_bounds((0, 0, 0), (1, 1, 1), 0)


# ------------------------------------------------------------------------------- carving
@pytest.mark.parametrize("sampling", ["nearest", "bilinear"])
@pytest.mark.parametrize("tolerance_px", [0, 1])
def test_coarse_to_fine_equals_dense(sampling, tolerance_px):
    """The coarse-to-fine carve gives exactly the values of looking up every voxel centre."""
    cams = ring(8, 40)
    sil = sphere_silhouettes(cams, centre=(0.004, -0.003, 0.002))
    sil[2, 10:14, 15:30] = False  # a notch, so the silhouettes are not all discs
    grid = VoxelGrid((-0.066, -0.07, -0.061), 0.0031, (40, 44, 38))
    occ = carve(sil, cams.K, cams.T_world_cam, grid, sampling=sampling, tolerance_px=tolerance_px)
    dil = torch.nn.functional.max_pool2d(
        sil.double()[:, None], 2 * tolerance_px + 1, stride=1, padding=tolerance_px
    )[:, 0].bool()
    ref = dense_carve(dil, cams, grid, sampling)
    torch.testing.assert_close(occ, ref, atol=1e-12, rtol=0)
    assert bool((occ > 0.5).any())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_coarse_to_fine_equals_dense_random_views(seed):
    """Random cameras around the object (any direction, 0.12-0.3 m away, some looking past it)
    and a union of two spheres: still exactly the dense carve."""
    g = torch.Generator().manual_seed(seed)
    V = 7
    direction = torch.nn.functional.normalize(
        torch.randn(V, 3, generator=g, dtype=torch.float64), dim=-1
    )
    eye = direction * (0.12 + 0.18 * torch.rand(V, 1, generator=g, dtype=torch.float64))
    target = 0.02 * torch.randn(V, 3, generator=g, dtype=torch.float64)
    up = torch.tensor([0.3, -0.2, 1.0], dtype=torch.float64)
    cams = PinholeCamera.looking_at(eye, target, 36, 30, FOV, up=up)
    sil = sphere_silhouettes(cams, 0.03, (0.01, 0.0, 0.0)) | sphere_silhouettes(
        cams, 0.02, (-0.02, 0.02, 0.01)
    )
    grid = VoxelGrid((-0.06, -0.055, -0.05), 0.0029, (41, 37, 35))
    for sampling in ("nearest", "bilinear"):
        occ = carve(sil, cams.K, cams.T_world_cam, grid, sampling=sampling, chunk_voxels=5000)
        torch.testing.assert_close(occ, dense_carve(sil, cams, grid, sampling), atol=1e-12, rtol=0)
        assert int((occ > 0.5).sum()) > 1000


def test_chunk_size_does_not_change_the_result(sphere36):
    cams, sil, grid = sphere36
    a = carve(sil, cams.K, cams.T_world_cam, grid, sampling="nearest")
    b = carve(sil, cams.K, cams.T_world_cam, grid, sampling="nearest", chunk_voxels=777)
    assert torch.equal(a, b)


def test_more_views_never_grow_the_hull(sphere36):
    cams, sil, grid = sphere36
    prev = None
    for step in (6, 3, 1):  # 6, 12, 36 views, each a superset of the one before
        occ = carve(sil[::step], cams.K[::step], cams.T_world_cam[::step], grid, sampling="nearest")
        m = occ > 0.5
        if prev is not None:
            assert bool((m & ~prev).sum() == 0)
            assert int(m.sum()) < int(prev.sum())
        prev = m


def test_device_and_dtype_follow_the_inputs(device, dtype):
    cams = ring(6, 32, dtype=dtype, device=device)
    sil = sphere_silhouettes(cams)
    grid = VoxelGrid.from_bounds((-0.07,) * 3, (0.07,) * 3, 20)
    occ = carve(sil, cams.K, cams.T_world_cam, grid)
    assert occ.dtype == dtype and occ.device.type == device.type
    assert occ.shape == grid.shape
    ref = carve(sil.cpu(), cams.K.cpu().double(), cams.T_world_cam.cpu().double(), grid)
    assert torch.equal(occ.cpu() > 0.5, ref > 0.5) or dtype == torch.float32
    # one K for all views gives the same as the stacked K
    one = carve(sil, cams.K[0], cams.T_world_cam, grid)
    assert torch.equal(one, occ)


# ------------------------------------------------------------------------------- the sphere
def test_sphere_hull_within_derived_bounds(sphere36):
    """Nearest sampling, no tolerance.

    Inward: a voxel centre deeper than ``e = (sqrt 2 / 2) (D + R) / f`` inside the sphere projects
    at least half a pixel diagonal inside every silhouette, so its nearest pixel is silhouette and
    it survives; a marching-cubes vertex lies halfway between a kept and a carved centre, so no
    vertex is nearer the centre than ``R - e - s / 2`` (``s`` the voxel size).

    Outward: a kept centre projects within half a pixel diagonal (an angle ``e_a = (sqrt 2 / 2) /
    f``) of a silhouette pixel, so it lies in the view cone of the sphere of radius
    ``R' = D sin(asin(R / D) + e_a)``. Two opposite cones meet inside the cylinder of radius
    ``Rc = R' D / sqrt(D^2 - R'^2)`` (the cone's radius at the axis), and ``V`` equally spaced views
    cut every horizontal slice of those cylinders to a regular ``V``-gon, so the hull lies in the
    ball of radius ``Rc / cos(pi / V)``; its vertices at most ``s / 2`` further out.
    """
    cams, sil, grid = sphere36
    V = sil.shape[0]
    hull = visual_hull(sil, cams.K, cams.T_world_cam, grid, sampling="nearest")
    f = float(cams.K[0, 0, 0])
    s = grid.voxel_size
    e = math.sqrt(0.5) * (D + R) / f
    assert e < s / 2  # so the bound below says: never smaller than the sphere by a voxel
    idx = torch.arange(grid.n_voxels)
    r_centre = grid.centers(idx, dtype=torch.float64).norm(dim=-1).view(grid.shape)
    assert bool(hull.mask[r_centre < R - e].all())
    mesh = hull.mesh()
    r_vert = np.linalg.norm(mesh.vertices, axis=1)
    assert r_vert.min() >= R - e - s / 2 - 1e-9 >= R - s
    r_prime = D * math.sin(math.asin(R / D) + math.sqrt(0.5) / f)
    r_out = r_prime * D / math.sqrt(D**2 - r_prime**2) / math.cos(math.pi / V) + s / 2
    assert r_vert.max() <= r_out
    # the Chamfer distance to the sphere is below the larger of the two one-sided bounds
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=5, radius=R)
    err = mesh_errors(mesh, sphere, n_samples=20000)
    assert err.chamfer_mm <= 1e3 * max(r_out - R, e + s / 2)
    assert err.hausdorff_mm <= 1e3 * max(r_out - R, e + s / 2) + 1e-6
    assert hull.volume >= 4 / 3 * math.pi * (R - e - s) ** 3


def test_sphere_hull_bilinear_mesh(sphere36):
    """Bilinear sampling: a watertight, outward mesh close to the sphere, consistent views."""
    import trimesh

    cams, sil, grid = sphere36
    hull = visual_hull(sil, cams.K, cams.T_world_cam, grid)
    assert hull.iou.shape == (36,) and float(hull.iou.min()) > 0.95
    mesh = hull.mesh()
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    assert mesh.volume == pytest.approx(hull.volume, rel=0.05)
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=R)
    err = mesh_errors(mesh, sphere, n_samples=20000)
    assert err.chamfer_mm < 1e3 * grid.voxel_size / 2
    assert err.normal_consistency > 0.97


def test_hull_mesh_is_closed_at_the_grid_boundary():
    grid = VoxelGrid((0.0, 0.0, 0.0), 0.01, (4, 5, 6))
    mesh = hull_mesh(torch.ones(grid.shape), grid)
    assert mesh.is_watertight and mesh.volume > 0
    assert mesh.bounds[0] == pytest.approx([0.0] * 3, abs=1e-12)  # halfway to the padding
    assert mesh.bounds[1] == pytest.approx([0.04, 0.05, 0.06])
    with pytest.raises(TorchreconError, match="empty volume"):
        hull_mesh(torch.zeros(grid.shape), grid)
    with pytest.raises(ShapeError, match="grid's shape"):
        hull_mesh(torch.ones(4, 5, 5), grid)


# ------------------------------------------------------------------------------- concave shapes
@pytest.mark.parametrize(
    "sdf, cavity",
    [
        # the torus' hole: points on the axis and around it, well inside the inner radius
        (sdf_torus, lambda p: (p[..., :2].norm(dim=-1) < 0.018) & (p[..., 2].abs() < 0.006)),
        # the bowl's inside, below the rim
        (sdf_bowl, lambda p: (p.norm(dim=-1) < 0.04) & (p[..., 2] < -0.004)),
    ],
    ids=["torus", "bowl"],
)
def test_concave_hull_is_a_superset_and_fills_the_concavity(sdf, cavity):
    cams = ring(24, 80)
    sil = traced_silhouettes(cams, sdf)
    grid = VoxelGrid.from_bounds((-0.07,) * 3, (0.07,) * 3, 48)
    hull = visual_hull(sil, cams.K, cams.T_world_cam, grid, sampling="nearest")
    centres = grid.centers(torch.arange(grid.n_voxels), dtype=torch.float64).view(*grid.shape, 3)
    e = math.sqrt(0.5) * (D + 0.07) / float(cams.K[0, 0, 0])
    inside = sdf(centres) < -e
    assert int(inside.sum()) > 100
    assert bool(hull.mask[inside].all())  # a superset of the shape
    hole = cavity(centres) & (sdf(centres) > 0)
    assert int(hole.sum()) > 10
    assert bool(hull.mask[hole].all())  # the concavity is filled
    assert hull.mesh().is_watertight


# ------------------------------------------------------------------------------- bad input
class TestBadInput:
    def test_too_few_views(self, sphere36):
        cams, sil, grid = sphere36
        with pytest.raises(TorchreconError, match="at least 3 views.*found 2"):
            visual_hull(sil[:2], cams.K[:2], cams.T_world_cam[:2], grid)

    def test_empty_silhouettes_are_named(self, sphere36):
        cams, sil, grid = sphere36
        bad = sil.clone()
        bad[[3, 17]] = False
        with pytest.raises(TorchreconError, match=r"empty silhouettes in views \[3, 17\]"):
            visual_hull(bad, cams.K, cams.T_world_cam, grid)

    def test_grid_that_does_not_contain_the_object(self, sphere36):
        cams, sil, grid = sphere36
        small = VoxelGrid.from_bounds((-0.07, -0.07, -0.07), (0.03, 0.07, 0.07), 40)
        with pytest.raises(TorchreconError, match=r"touching the grid's x-max face") as e:
            visual_hull(sil, cams.K, cams.T_world_cam, small)
        assert "\n" not in str(e.value)
        tiny = VoxelGrid.from_bounds((-0.02,) * 3, (0.02,) * 3, 16)
        with pytest.raises(TorchreconError, match="x-min, x-max, y-min, y-max, z-min, z-max"):
            visual_hull(sil, cams.K, cams.T_world_cam, tiny)

    @pytest.mark.parametrize("shift", [0.005, 0.01])
    def test_an_object_that_moved_is_named(self, sphere36, shift):
        """The object slid sideways by 10 % or 20 % of its radius before view 5."""
        cams, sil, grid = sphere36
        moved = sil.clone()
        moved[5] = sphere_silhouettes(cams[5], centre=(0.0, shift, 0.0))[0]
        with pytest.raises(TorchreconError, match=r"found views \[5\] disagreeing") as e:
            visual_hull(moved, cams.K, cams.T_world_cam, grid)
        assert "\n" not in str(e.value)
        # without the check the hull is returned, and the moved view is the worst one
        hull = visual_hull(moved, cams.K, cams.T_world_cam, grid, min_iou=0.0, max_drop=1.0)
        assert int(hull.iou.argmin()) == 5

    def test_a_wrong_turntable_axis_is_refused(self):
        cams = ring(24, 64)
        sil = sphere_silhouettes(cams, radius=0.03, centre=(0.0, 0.03, 0.0))
        # poses from a turntable whose axis is tilted by 25 degrees about x: the object on it
        # sweeps a circle the silhouettes do not show
        tilt = torch.eye(4, dtype=torch.float64)
        c, s = math.cos(math.radians(25)), math.sin(math.radians(25))
        tilt[1:3, 1:3] = torch.tensor([[c, -s], [s, c]], dtype=torch.float64)
        a = torch.arange(24, dtype=torch.float64) * 2 * math.pi / 24
        rot = torch.zeros(24, 4, 4, dtype=torch.float64)
        rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1] = a.cos(), -a.sin(), a.sin(), a.cos()
        rot[:, 2, 2] = rot[:, 3, 3] = 1.0
        T_wrong = tilt @ rot @ torch.linalg.inv(tilt) @ cams.T_world_cam[0]
        grid = VoxelGrid.from_bounds((-0.08,) * 3, (0.08,) * 3, 40)
        with pytest.raises(TorchreconError, match="disagreeing"):
            visual_hull(sil, cams.K, T_wrong, grid)

    def test_a_carve_that_leaves_nothing(self, sphere36):
        cams, sil, grid = sphere36
        eye = cams.centers
        away = PinholeCamera.looking_at(eye, 2 * eye, 96, 96, FOV)  # every camera looks outward
        with pytest.raises(TorchreconError, match="no voxel inside all 36 silhouettes"):
            visual_hull(sil, away.K, away.T_world_cam, grid)

    @pytest.mark.parametrize(
        "what, match",
        [
            ("K", "K: expected shape"),
            ("T", "T_world_cam: expected shape"),
            ("sil", "silhouettes: expected shape"),
            ("count", "T_world_cam: expected shape"),
            ("dtype", "T_world_cam: expected dtype"),
        ],
    )
    def test_shapes(self, sphere36, what, match):
        cams, sil, grid = sphere36
        K, T = cams.K, cams.T_world_cam
        if what == "K":
            K = K[:, :2]
        elif what == "T":
            T = T[:, :3]
        elif what == "sil":
            sil = sil[0]
        elif what == "count":
            T = T[:5]
        else:
            T = T.float()
        with pytest.raises(ShapeError, match=match):
            carve(sil, K, T, grid)

    def test_bad_options(self, sphere36):
        cams, sil, grid = sphere36
        with pytest.raises(TorchreconError, match="sampling"):
            carve(sil, cams.K, cams.T_world_cam, grid, sampling="cubic")
        with pytest.raises(TorchreconError, match="tolerance_px"):
            carve(sil, cams.K, cams.T_world_cam, grid, tolerance_px=-1)

    def test_reprojection_iou_of_an_empty_volume_is_zero(self, sphere36):
        cams, sil, grid = sphere36
        iou = reprojection_iou(
            torch.zeros(grid.shape, dtype=torch.bool), grid, sil, cams.K, cams.T_world_cam
        )
        assert iou.shape == (36,) and float(iou.abs().max()) == 0.0
