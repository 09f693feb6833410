"""PCA normals on grids and point sets, the eigenvector helper, depth_to_points."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrecon.errors import ShapeError
from torchrecon.geometry.cameras import PinholeCamera
from torchrecon.geometry.normals import (
    depth_to_points,
    grid_window_gather,
    grid_window_select,
    knn_indices,
    pca_normals_grid,
    pca_normals_points,
    smallest_eigenvector,
)
from torchrecon.geometry.transforms import (
    axis_angle_to_matrix,
    se3_from_rt,
    transform_directions,
    transform_points,
)

SETTINGS = settings(max_examples=25, deadline=None)
rigid = st.tuples(
    st.tuples(*[st.floats(-2.0, 2.0) for _ in range(3)]),
    st.tuples(*[st.floats(-3.0, 3.0) for _ in range(3)]),
)


def _angle_deg(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.rad2deg(torch.acos((a * b).sum(-1).clamp(-1.0, 1.0)))


def _plane_grid(H, W, a=0.3, b=-0.2, c=1.5, step=0.01, dtype=torch.float64, device="cpu"):
    """Points of the plane z = a x + b y + c on a regular (x, y) grid, (1, H, W, 3)."""
    v, u = torch.meshgrid(
        torch.arange(H, dtype=dtype, device=device),
        torch.arange(W, dtype=dtype, device=device),
        indexing="ij",
    )
    x, y = u * step, v * step
    return torch.stack([x, y, a * x + b * y + c], -1)[None]


def _sphere_view(H=48, W=48, dtype=torch.float64, centre=(0.0, 0.0, 1.0), radius=0.3):
    """A camera at the origin looking at a sphere: (points, hit mask, true normals, ray dirs)."""
    cam = PinholeCamera.from_fov(W, H, math.radians(40), torch.eye(4, dtype=dtype))
    _, d = cam.pixel_rays()
    d = d[0, :, :, 0]
    c = torch.tensor(centre, dtype=dtype)
    b = -(d * c).sum(-1)
    disc = b * b - ((c * c).sum() - radius**2)
    hit = disc > 0
    t = -b - torch.sqrt(disc.clamp_min(0))
    p = torch.where(hit[..., None], d * t[..., None], torch.full_like(d, float("nan")))
    return p[None], hit[None], ((p - c) / radius)[None], d[None]


class TestSmallestEigenvector:
    def test_known_answer(self):
        R = axis_angle_to_matrix(torch.tensor([0.3, -0.5, 0.2], dtype=torch.float64))
        C = R @ torch.diag(torch.tensor([0.1, 1.0, 2.0], dtype=torch.float64)) @ R.T
        v, evals = smallest_eigenvector(C)
        torch.testing.assert_close(evals, torch.tensor([0.1, 1.0, 2.0], dtype=torch.float64))
        assert abs(float(v @ R[:, 0])) == pytest.approx(1.0, abs=1e-12)

    @pytest.mark.parametrize("spectrum", [(0.1, 1.0, 2.0), (0.1, 1.0, 1.0)])
    def test_gradcheck_sign_invariant(self, spectrum):
        """Also with the two larger eigenvalues repeated, where eigh's own backward is NaN."""
        R = axis_angle_to_matrix(torch.tensor([0.3, -0.5, 0.2], dtype=torch.float64))
        C = R @ torch.diag(torch.tensor(spectrum, dtype=torch.float64)) @ R.T
        C = C.requires_grad_()

        def f(C):
            S = 0.5 * (C + C.transpose(-1, -2))
            v, lam = smallest_eigenvector(S)
            return v.unsqueeze(-1) * v.unsqueeze(-2), lam[..., 0]

        assert torch.autograd.gradcheck(f, (C,))

    def test_bad_input(self):
        with pytest.raises(ShapeError, match="C:"):
            smallest_eigenvector(torch.eye(4))


def _random_sym(n: int, spectrum=None, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """``n`` symmetric matrices ``Q diag(l) Q^T`` (float64) and their spectra ``(n, 3)``."""
    g = torch.Generator().manual_seed(seed)
    Q, _ = torch.linalg.qr(torch.randn(n, 3, 3, dtype=torch.float64, generator=g))
    if spectrum is None:
        lam = torch.rand(n, 3, dtype=torch.float64, generator=g)
    else:
        lam = torch.tensor(spectrum, dtype=torch.float64).expand(n, 3)
    return Q @ torch.diag_embed(lam) @ Q.transpose(-1, -2), lam


def _misalign(v: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """``1 - |cos|`` between unit vectors (sign-free), in float64."""
    return 1.0 - (v.double() * ref.double()).sum(-1).abs()


class TestSmallestEigenvectorClosedForm:
    """The closed form against ``torch.linalg.eigh`` (float64 reference), near-degenerate cases
    included; gradients by gradcheck and against eigh's own backward."""

    # (spectrum, float32 bound on 1 - |cos| relative to eigh's own float32 error)
    CASES = [
        None,  # random spectra, gaps down to ~1e-4
        (1e-6, 0.5, 0.5),  # a plane seen head-on: larger pair repeated
        (0.0, 0.5, 0.5),  # exactly planar
        (1e-7, 0.4, 0.6),
        (0.3, 0.3 + 1e-3, 0.4),  # smallest pair 1e-3 apart (the PCA's validity limit)
    ]

    @pytest.mark.parametrize("spectrum", CASES)
    def test_against_eigh_float64(self, spectrum):
        C, _ = _random_sym(4000, spectrum)
        e, V = torch.linalg.eigh(C)
        v, lam = smallest_eigenvector(C)
        gap = (e[:, 1] - e[:, 0]) / e[:, 2]
        keep = gap > 1e-6  # where the smallest eigenvector is defined to float64 precision
        assert float(_misalign(v, V[..., 0])[keep].max()) < 1e-11
        torch.testing.assert_close(lam[:, 0], e[:, 0], atol=1e-12, rtol=0)
        torch.testing.assert_close(lam, e, atol=2e-7, rtol=0)  # l_mid, l_max: ~sqrt(eps)
        assert torch.isfinite(v).all() and torch.allclose(v.norm(dim=-1), torch.ones(4000).double())

    @pytest.mark.parametrize("spectrum", CASES)
    def test_float32_as_accurate_as_eigh(self, spectrum):
        C, _ = _random_sym(4000, spectrum, seed=1)
        e, V = torch.linalg.eigh(C)
        C32 = C.float()
        v, lam = smallest_eigenvector(C32)
        _, V32 = torch.linalg.eigh(C32)
        gap = (e[:, 1] - e[:, 0]) / e[:, 2]
        keep = gap > 1e-3  # the PCA normals' own validity limit (_cov_normal)
        ours = _misalign(v, V[..., 0])[keep].max()
        theirs = _misalign(V32[..., 0], V[..., 0])[keep].max()
        assert v.dtype == torch.float32
        assert float(ours) <= max(2.0 * float(theirs), 1e-6)
        assert float((lam[:, 0].double() - e[:, 0])[keep].abs().max()) < 2e-6

    def test_rank_deficient_never_nan(self):
        a = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
        C = torch.stack(
            [
                torch.zeros(3, 3, dtype=torch.float64),  # all eigenvalues 0
                torch.eye(3, dtype=torch.float64),  # all repeated
                torch.outer(a, a),  # rank 1: l0 = l1 = 0
            ]
        )
        v, lam = smallest_eigenvector(C)
        assert torch.isfinite(v).all() and torch.isfinite(lam).all()
        torch.testing.assert_close(v.norm(dim=-1), torch.ones(3, dtype=torch.float64))
        # still an eigenvector of the smallest eigenvalue where it is not unique
        torch.testing.assert_close((C @ v[..., None])[..., 0], lam[:, :1] * v, atol=1e-12, rtol=0)

    def test_backward_matches_eigh(self):
        C, _ = _random_sym(64, (0.1, 0.7, 1.3), seed=2)
        g = torch.randn(64, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
        Ca = C.clone().requires_grad_()
        v, _ = smallest_eigenvector(Ca)
        sign = torch.sign((v.detach() * torch.linalg.eigh(C)[1][..., 0]).sum(-1, keepdim=True))
        ((v * sign) * g).sum().backward()
        Cb = C.clone().requires_grad_()
        _, V = torch.linalg.eigh(0.5 * (Cb + Cb.transpose(-1, -2)))
        (V[..., 0] * g).sum().backward()
        torch.testing.assert_close(Ca.grad, Cb.grad, atol=1e-10, rtol=1e-8)

    @pytest.mark.parametrize(
        "spectrum", [(0.1, 1.0, 2.0), (0.1, 1.0, 1.0), (1e-4, 0.5, 0.5 + 1e-9), (0.2, 0.21, 0.9)]
    )
    def test_gradcheck_vector_and_eigenvalues(self, spectrum):
        C, _ = _random_sym(3, spectrum, seed=4)
        C = C.requires_grad_()

        def f(C):
            v, lam = smallest_eigenvector(0.5 * (C + C.transpose(-1, -2)))
            return v.unsqueeze(-1) * v.unsqueeze(-2), lam

        # all three eigenvalues are differentiated only where the larger two are separated
        if spectrum[2] - spectrum[1] > 1e-6:
            assert torch.autograd.gradcheck(f, (C,))
        else:
            assert torch.autograd.gradcheck(lambda C: (f(C)[0], f(C)[1][..., 0]), (C,))
            # the repeated pair's sum is still differentiable
            assert torch.autograd.gradcheck(lambda C: f(C)[1][..., 1:].sum(-1), (C,))

    def test_device_dtype_follow_input(self, device, dtype):
        C, _ = _random_sym(5, (0.1, 0.5, 1.0))
        C = C.to(device=device, dtype=dtype)
        v, lam = smallest_eigenvector(C)
        assert v.dtype == dtype and lam.dtype == dtype and v.device == C.device


class TestPcaNormalsGrid:
    def test_shapes_dtype_device(self, device, dtype):
        pts = _plane_grid(6, 7, dtype=dtype, device=device).expand(2, -1, -1, -1)
        valid = torch.ones(2, 6, 7, dtype=torch.bool, device=device)
        n, ok = pca_normals_grid(pts, valid)
        assert n.shape == (2, 6, 7, 3) and ok.shape == (2, 6, 7) and ok.dtype == torch.bool
        assert n.dtype == dtype and n.device.type == device.type

    @pytest.mark.parametrize("window", [3, 5])
    def test_tilted_plane(self, window, dtype):
        a, b = 0.3, -0.2
        pts = _plane_grid(9, 11, a, b, dtype=dtype)
        n, ok = pca_normals_grid(pts, torch.ones(1, 9, 11, dtype=torch.bool), window=window)
        expected = torch.tensor([a, b, -1.0], dtype=dtype)
        expected = expected / expected.norm()  # facing -z by default
        assert ok.all()
        tol = 1e-5 if dtype == torch.float32 else 1e-12
        torch.testing.assert_close(n, expected.expand_as(n), atol=tol, rtol=0)

    def test_far_from_origin_float32(self):
        """Two-pass centring keeps float32 accurate for small patches far away."""
        pts = _plane_grid(8, 8, 0.3, -0.2, c=50.0, step=1e-3, dtype=torch.float32)
        valid = torch.ones(1, 8, 8, dtype=torch.bool)
        n, ok = pca_normals_grid(pts, valid)
        # the same float32 points evaluated in float64: only the arithmetic differs (raw moments
        # in float32 would lose every digit here: 50^2 against a variance of 1e-6)
        n64, _ = pca_normals_grid(pts.double(), valid)
        assert ok.all() and float(_angle_deg(n.double(), n64).max()) < 0.05  # measured 0.035

    def test_sphere(self, dtype):
        p, hit, n_true, d = _sphere_view(dtype=dtype)
        n, ok = pca_normals_grid(p, hit)
        assert not torch.isnan(n).any()
        assert bool(ok.sum() >= 0.95 * hit.sum())
        facing = -(d * n_true).sum(-1) > 0.7  # away from the grazing rim
        err = _angle_deg(n, n_true)[ok & facing]
        assert float(err.max()) < 0.25  # measured 0.21 degrees (3x3 window, 48x48 view)
        # toward the camera everywhere, with or without the explicit viewpoint
        assert bool(((n * p).sum(-1)[ok] <= 0).all())
        n_vp, _ = pca_normals_grid(p, hit, viewpoint=torch.zeros(1, 3, dtype=dtype))
        torch.testing.assert_close(n_vp, n)

    def test_viewpoint_orientation(self):
        pts = _plane_grid(5, 5)
        valid = torch.ones(1, 5, 5, dtype=torch.bool)
        n_below, _ = pca_normals_grid(
            pts, valid, viewpoint=torch.tensor([0.0, 0.0, 100.0]).double()
        )
        n_above, _ = pca_normals_grid(pts, valid)
        torch.testing.assert_close(n_below, -n_above)
        assert (n_below[..., 2] > 0).all()

    def test_invalid_pixels_flagged_never_nan(self):
        pts = _plane_grid(6, 6).clone()
        valid = torch.ones(1, 6, 6, dtype=torch.bool)
        valid[0, :, 3:] = False
        pts[0, :, 3:] = float("nan")
        valid[0, 0, 0] = True
        # an isolated pixel: only itself and no valid neighbours
        iso_pts = _plane_grid(5, 5)
        iso_valid = torch.zeros(1, 5, 5, dtype=torch.bool)
        iso_valid[0, 2, 2] = True
        iso_valid[0, 2, 3] = True  # two points: still too few
        n, ok = pca_normals_grid(pts, valid)
        assert not torch.isnan(n).any()
        assert not ok[0, :, 3:].any() and ok[0, :, :3].all()
        assert (n[0, :, 3:] == 0).all()
        n2, ok2 = pca_normals_grid(iso_pts, iso_valid)
        assert not ok2.any() and (n2 == 0).all()

    def test_collinear_window_invalid(self):
        pts = _plane_grid(1, 8).expand(1, 3, 8, 3).clone()  # every row the same: a line
        n, ok = pca_normals_grid(pts, torch.ones(1, 3, 8, dtype=torch.bool))
        assert not ok.any() and (n == 0).all()

    def test_min_valid_counts_window_points(self):
        pts = _plane_grid(3, 3)
        valid = torch.zeros(1, 3, 3, dtype=torch.bool)
        valid[0, 1, 1] = valid[0, 0, 1] = valid[0, 1, 0] = True  # three non-collinear points
        _, ok3 = pca_normals_grid(pts, valid)
        _, ok4 = pca_normals_grid(pts, valid, min_valid=4)
        assert bool(ok3[0, 1, 1]) and not ok4.any()

    def test_batch_invariance(self):
        p, hit, _, _ = _sphere_view(24, 24)
        pts = torch.cat([p, _plane_grid(24, 24)])
        valid = torch.cat([hit, torch.ones(1, 24, 24, dtype=torch.bool)])
        n, ok = pca_normals_grid(pts, valid)
        for b in range(2):
            nb, okb = pca_normals_grid(pts[b : b + 1], valid[b : b + 1])
            torch.testing.assert_close(n[b : b + 1], nb)
            assert torch.equal(ok[b : b + 1], okb)

    def test_chunk_rows_invariance(self):
        p, hit, _, _ = _sphere_view(20, 20)
        n, ok = pca_normals_grid(p, hit)
        for rows in (1, 3, 7):
            n_c, ok_c = pca_normals_grid(p, hit, window=3, chunk_rows=rows)
            torch.testing.assert_close(n_c, n, atol=0, rtol=0)
            assert torch.equal(ok_c, ok)
        n5, _ = pca_normals_grid(p, hit, window=5)
        torch.testing.assert_close(pca_normals_grid(p, hit, window=5, chunk_rows=4)[0], n5)

    @SETTINGS
    @given(pose=rigid)
    def test_rigid_equivariance(self, pose):
        """Moving the points and the viewpoint rigidly moves the normals the same way."""
        T = se3_from_rt(
            axis_angle_to_matrix(torch.tensor(pose[0]).double()), torch.tensor(pose[1]).double()
        )
        p, hit, _, _ = _sphere_view(12, 12)
        vp = torch.zeros(1, 3, dtype=torch.float64)
        n, ok = pca_normals_grid(p, hit, viewpoint=vp)
        p_moved = torch.where(
            hit[..., None], transform_points(T, p.reshape(1, -1, 3)).reshape(p.shape), p
        )
        n2, ok2 = pca_normals_grid(p_moved, hit, viewpoint=transform_points(T, vp))
        assert torch.equal(ok, ok2)
        expected = transform_directions(T, n[ok])
        torch.testing.assert_close(n2[ok2], expected, atol=1e-9, rtol=0)

    def test_gradcheck_curved(self):
        v, u = torch.meshgrid(torch.arange(5.0), torch.arange(5.0), indexing="ij")
        x, y = 0.1 * u.double(), 0.1 * v.double()
        pts = torch.stack([x, y, 1 + 0.3 * x**2 + 0.2 * x * y - 0.1 * y**2], -1)[None]
        valid = torch.ones(1, 5, 5, dtype=torch.bool)
        valid[0, 0, 4] = False
        pts = pts.requires_grad_()
        assert torch.autograd.gradcheck(lambda p: pca_normals_grid(p, valid)[0], (pts,))

    def test_gradcheck_frontal_plane(self):
        """A square grid on a plane facing the camera: the two larger eigenvalues coincide."""
        pts = _plane_grid(4, 4, a=0.0, b=0.0).requires_grad_()
        valid = torch.ones(1, 4, 4, dtype=torch.bool)
        assert torch.autograd.gradcheck(lambda p: pca_normals_grid(p, valid)[0], (pts,))

    def test_gradient_finite_with_nan_holes(self):
        p, hit, _, _ = _sphere_view(16, 16)
        p = p.clone().requires_grad_()
        n, ok = pca_normals_grid(p, hit)
        (n * torch.arange(3.0).double()).sum().backward()
        assert torch.isfinite(p.grad).all()
        assert (p.grad[~hit] == 0).all()

    def test_bad_input(self):
        pts = _plane_grid(4, 4)
        valid = torch.ones(1, 4, 4, dtype=torch.bool)
        with pytest.raises(ShapeError, match="points"):
            pca_normals_grid(pts[0], valid)
        with pytest.raises(ShapeError, match="valid"):
            pca_normals_grid(pts, valid[:, :3])
        with pytest.raises(ShapeError, match="valid.*bool"):
            pca_normals_grid(pts, valid.float())
        with pytest.raises(ShapeError, match="window"):
            pca_normals_grid(pts, valid, window=4)
        with pytest.raises(ShapeError, match="viewpoint"):
            pca_normals_grid(pts, valid, viewpoint=torch.zeros(3, 3).double())
        with pytest.raises(ShapeError, match="viewpoint"):
            pca_normals_grid(pts, valid, viewpoint=torch.zeros(1, 1, 3).double())


class TestKnnIndices:
    def test_brute_and_kdtree_agree(self):
        g = torch.Generator().manual_seed(0)
        pts = torch.randn(2, 300, 3, generator=g, dtype=torch.float64)
        q = torch.randn(2, 50, 3, generator=g, dtype=torch.float64)
        i1 = knn_indices(q, pts, 8, method="brute", chunk=7)
        i2 = knn_indices(q, pts, 8, method="kdtree")
        d1 = torch.gather(torch.cdist(q, pts), 2, i1)
        d2 = torch.gather(torch.cdist(q, pts), 2, i2)
        torch.testing.assert_close(d1, d2)
        assert (d1[..., 1:] >= d1[..., :-1]).all()  # sorted
        full = torch.cdist(q, pts).topk(8, largest=False).values
        torch.testing.assert_close(d1, full)

    def test_self_first(self):
        pts = torch.randn(1, 100, 3, dtype=torch.float64)
        idx = knn_indices(pts, pts, 4)
        assert torch.equal(idx[0, :, 0], torch.arange(100))

    def test_bad_input(self):
        with pytest.raises(ShapeError, match="k:"):
            knn_indices(torch.zeros(1, 2, 3), torch.zeros(1, 4, 3), 5)
        with pytest.raises(ShapeError, match="method"):
            knn_indices(torch.zeros(1, 2, 3), torch.zeros(1, 4, 3), 2, method="ball")


class TestPcaNormalsPoints:
    def _sphere_points(self, n=2000, seed=0, dtype=torch.float64):
        g = torch.Generator().manual_seed(seed)
        d = torch.randn(1, n, 3, generator=g, dtype=dtype)
        return d / d.norm(dim=-1, keepdim=True)

    def test_sphere_outward_by_default(self, dtype):
        p = self._sphere_points(dtype=dtype) * 0.5 + torch.tensor([1.0, -2.0, 3.0], dtype=dtype)
        n = pca_normals_points(p, k=16)
        n_true = (p - torch.tensor([1.0, -2.0, 3.0], dtype=dtype)) / 0.5
        err = _angle_deg(n, n_true)
        assert n.dtype == dtype
        # measured max 5.4 / 4.0 and mean 1.19 / 1.20 degrees (float32 / float64, N=2000, k=16)
        assert float(err.max()) < 6.0 and float(err.mean()) < 1.3

    def test_viewpoint(self):
        p = self._sphere_points()
        n = pca_normals_points(p, k=12, viewpoint=torch.zeros(3, dtype=torch.float64))
        assert ((n * p).sum(-1) < 0).all()  # toward the inner viewpoint

    def test_plane_exact_and_chunk_invariant(self):
        g = torch.Generator().manual_seed(3)
        xy = torch.rand(1, 500, 2, generator=g, dtype=torch.float64)
        p = torch.cat([xy, (0.2 * xy[..., :1] - 0.5 * xy[..., 1:] + 2.0)], -1)
        n_true = torch.tensor([0.2, -0.5, -1.0], dtype=torch.float64)
        n_true = n_true / n_true.norm()
        n = pca_normals_points(p, k=10, viewpoint=torch.tensor([0.0, 0.0, 0.0]).double())
        torch.testing.assert_close(n, n_true.expand_as(n), atol=1e-10, rtol=0)
        n_chunk = pca_normals_points(
            p, k=10, viewpoint=torch.zeros(3).double(), chunk=33, method="brute"
        )
        torch.testing.assert_close(n_chunk, n, atol=1e-10, rtol=0)

    def _torus(self, n=3000, seed=0):
        g = torch.Generator().manual_seed(seed)
        u = torch.rand(n, generator=g, dtype=torch.float64) * 2 * math.pi
        v = torch.rand(n, generator=g, dtype=torch.float64) * 2 * math.pi
        ring = 1.0 + 0.3 * torch.cos(v)
        p = torch.stack([ring * torch.cos(u), ring * torch.sin(u), 0.3 * torch.sin(v)], -1)
        n_true = torch.stack(
            [torch.cos(v) * torch.cos(u), torch.cos(v) * torch.sin(u), torch.sin(v)], -1
        )
        return p[None], n_true[None]

    def test_propagation_fixes_non_convex_orientation(self):
        p, n_true = self._torus()
        n_rule = pca_normals_points(p, k=12)
        n_prop = pca_normals_points(p, k=12, propagate=True)
        outward_rule = float(((n_rule * n_true).sum(-1) > 0).double().mean())
        assert outward_rule < 0.7  # the inner half of the ring faces the centroid
        assert bool(((n_prop * n_true).sum(-1) > 0).all())
        # same lines, only the signs change
        torch.testing.assert_close(n_prop.abs(), n_rule.abs())

    def test_propagation_per_connected_part(self):
        s = self._sphere_points(1500, 4)
        off = torch.tensor([3.0, 0.0, 0.0], dtype=torch.float64)
        pts = torch.cat([0.5 * s + off, 0.5 * s - off], dim=1)
        n_true = torch.cat([s, s], dim=1)
        for vp in (None, torch.zeros(3, dtype=torch.float64)):
            n = pca_normals_points(pts, k=10, viewpoint=vp, propagate=True)
            assert bool(((n * n_true).sum(-1) > 0).all())

    @SETTINGS
    @given(pose=rigid)
    def test_rigid_equivariance(self, pose):
        T = se3_from_rt(
            axis_angle_to_matrix(torch.tensor(pose[0]).double()), torch.tensor(pose[1]).double()
        )
        p = self._sphere_points(300, 5) * torch.tensor([1.0, 0.7, 0.4], dtype=torch.float64)
        n = pca_normals_points(p, k=10)
        n2 = pca_normals_points(transform_points(T, p), k=10)
        torch.testing.assert_close(n2, transform_directions(T, n), atol=1e-9, rtol=0)

    def test_degenerate_line(self):
        p = torch.linspace(0, 1, 20, dtype=torch.float64)[None, :, None] * torch.ones(3).double()
        n, ok = pca_normals_points(p, k=5, return_valid=True)
        assert not ok.any() and (n == 0).all()

    def test_batch_invariance(self):
        p = torch.cat([self._sphere_points(300, 1), self._sphere_points(300, 2)])
        n = pca_normals_points(p, k=8)
        for b in range(2):
            torch.testing.assert_close(n[b : b + 1], pca_normals_points(p[b : b + 1], k=8))

    def test_gradient_finite(self):
        p = self._sphere_points(200).requires_grad_()
        pca_normals_points(p, k=8).sum().backward()
        assert torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0

    def test_bad_input(self):
        with pytest.raises(ShapeError, match="k:"):
            pca_normals_points(torch.zeros(1, 10, 3), k=2)
        with pytest.raises(ShapeError, match="k:"):
            pca_normals_points(torch.zeros(1, 10, 3), k=11)
        with pytest.raises(ShapeError, match="points"):
            pca_normals_points(torch.zeros(10, 3))
        with pytest.raises(ShapeError, match="viewpoint"):
            pca_normals_points(torch.rand(1, 10, 3), k=4, viewpoint=torch.zeros(2, 3))


class TestDepthToPoints:
    def _cam(self, dtype=torch.float64):
        R = axis_angle_to_matrix(torch.tensor([0.1, 0.2, -0.1], dtype=dtype))
        T = se3_from_rt(R, torch.tensor([0.3, -0.2, 0.1], dtype=dtype))
        return PinholeCamera.from_fov(8, 6, 1.0, T)

    def test_projects_back_to_pixels(self, dtype):
        cam = self._cam(dtype)
        depth = 1.0 + torch.rand(2, 6, 8, dtype=dtype)
        p = depth_to_points(depth, cam)
        assert p.shape == (2, 6, 8, 3) and p.dtype == dtype
        uv, z = cam.project(p.reshape(2, -1, 3))
        tol = 1e-4 if dtype == torch.float32 else 1e-10
        torch.testing.assert_close(
            uv, cam.pixel_grid().reshape(1, -1, 2).expand(2, -1, -1), atol=tol, rtol=0
        )
        torch.testing.assert_close(z, depth.reshape(2, -1), atol=tol, rtol=0)

    def test_camera_frame(self):
        cam = self._cam()
        depth = torch.full((1, 6, 8), 2.0, dtype=torch.float64)
        p = depth_to_points(depth, cam, frame="camera")
        assert (p[..., 2] == 2.0).all()
        torch.testing.assert_close(
            depth_to_points(depth, cam),
            (p.reshape(1, -1, 3) @ cam.T_world_cam[0, :3, :3].T + cam.centers).reshape(1, 6, 8, 3),
        )

    def test_normals_of_a_depth_map(self):
        """depth_to_points + pca_normals_grid: a fronto-parallel wall has normal -z_cam."""
        cam = self._cam()
        p = depth_to_points(torch.full((1, 6, 8), 2.0, dtype=torch.float64), cam)
        n, ok = pca_normals_grid(p, torch.ones(1, 6, 8, dtype=torch.bool), viewpoint=cam.centers)
        torch.testing.assert_close(n[ok], (-cam.T_world_cam[0, :3, 2]).expand(int(ok.sum()), 3))

    def test_bad_input(self):
        cam = self._cam()
        with pytest.raises(ShapeError, match="image size"):
            depth_to_points(torch.ones(1, 5, 8, dtype=torch.float64), cam)
        with pytest.raises(ShapeError, match="frame"):
            depth_to_points(torch.ones(1, 6, 8, dtype=torch.float64), cam, frame="gl")


def test_grid_normals_on_a_sparse_mask_match_a_dense_reference():
    """Only the windows that can give a normal are solved (on a sparse mask most are not): the
    normals equal an explicit per-window covariance + ``eigh`` reference, the mask is the valid
    centres with full windows, and the gradient passes gradcheck."""
    from torchrecon.geometry.normals import pca_normals_grid

    g = torch.Generator().manual_seed(3)
    H, W = 14, 12
    yy, xx = torch.meshgrid(
        torch.linspace(-1, 1, H, dtype=torch.float64),
        torch.linspace(-1, 1, W, dtype=torch.float64),
        indexing="ij",
    )
    z = 2.0 + 0.3 * xx * xx - 0.2 * yy + 0.02 * torch.rand(H, W, generator=g, dtype=torch.float64)
    pts = torch.stack([xx, yy, z], -1)[None].repeat(2, 1, 1, 1)
    pts[1, ..., 2] += 0.1 * xx
    valid = (xx * xx + yy * yy < 0.45)[None].repeat(2, 1, 1)
    valid[1, 3, 4] = False
    assert float(valid.double().mean()) < 0.5
    n, ok = pca_normals_grid(pts, valid, min_valid=9)
    # reference: the 3 x 3 windows by shifted slices, eigh per window
    vp = torch.nn.functional.pad(valid.double(), (1, 1, 1, 1))
    full = sum(
        vp[:, 1 + dy : 1 + dy + H, 1 + dx : 1 + dx + W] for dy in (-1, 0, 1) for dx in (-1, 0, 1)
    )
    want_ok = valid & (full == 9)
    assert int(want_ok.sum()) > 20 and torch.equal(ok, want_ok)
    pp = torch.nn.functional.pad(pts, (0, 0, 1, 1, 1, 1))
    win = torch.stack(
        [pp[:, 1 + dy : 1 + dy + H, 1 + dx : 1 + dx + W] for dy in (-1, 0, 1) for dx in (-1, 0, 1)],
        -2,
    )  # (2, H, W, 9, 3)
    q = win - win.mean(-2, keepdim=True)
    C = q.transpose(-1, -2) @ q / 9
    ref = torch.linalg.eigh(C[want_ok])[1][..., 0]
    dot = (n[want_ok] * ref).sum(-1).abs()
    assert torch.allclose(dot, torch.ones_like(dot), atol=1e-12)
    assert bool((n[~want_ok] == 0).all())
    small = pts[:, 3:10, 2:9].clone().requires_grad_(True)
    vs = valid[:, 3:10, 2:9]

    def f(x):
        return pca_normals_grid(x, vs, min_valid=9)[0]

    assert torch.autograd.gradcheck(f, (small,), eps=1e-6, atol=1e-6)


def _bumpy_grid(dtype, nan: bool, B: int = 2, H: int = 11, W: int = 13, seed: int = 3):
    """A noisy paraboloid patch with a random mask (and a NaN point inside the mask)."""
    g = torch.Generator().manual_seed(seed)
    yy, xx = torch.meshgrid(
        torch.arange(H, dtype=dtype), torch.arange(W, dtype=dtype), indexing="ij"
    )
    z = 5.0 + 0.02 * (xx - 6) ** 2 + 0.03 * (yy - 5) ** 2
    pts = torch.stack([xx * 0.1, yy * 0.1, z], -1).expand(B, H, W, 3).clone()
    pts = pts + 1e-3 * torch.randn(pts.shape, generator=g, dtype=dtype)
    valid = torch.rand(B, H, W, generator=g) > 0.2
    if nan:
        pts[0, 4, 5] = float("nan")
    return pts, valid


class TestGatheredWindows:
    """``select`` + ``gather`` (the windows' pixels gathered, not the grid unfolded)."""

    @pytest.mark.parametrize("window", [3, 5])
    def test_gather_indices_are_the_unfold_columns(self, window):
        B, H, W, r = 2, 7, 9, window // 2
        valid = torch.rand(B, H, W, generator=torch.Generator().manual_seed(0)) > 0.3
        sel = grid_window_select(valid, window, 3)
        gat = grid_window_gather(sel, (B, H, W), window)
        grid = torch.arange(B * (H + 2 * r) * (W + 2 * r), dtype=torch.float64)
        cols = torch.nn.functional.unfold(grid.reshape(B, 1, H + 2 * r, W + 2 * r), window)
        cols = cols.permute(1, 0, 2).reshape(window * window, -1)[:, sel]  # (k2, M)
        assert gat.shape == (window * window * sel.shape[0],)
        assert torch.equal(grid[gat].reshape(window * window, -1), cols)

    @pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
    @pytest.mark.parametrize("nan", [False, True])
    @pytest.mark.parametrize("window", [3, 5])
    @pytest.mark.parametrize("viewpoint", [False, True])
    def test_same_bits_as_the_unfold(self, dtype, nan, window, viewpoint):
        """Normals, flags and the gradient equal the ``select`` path's bit for bit, and the
        whole-grid path's where every point in the mask is finite (the same windows solved);
        with a non-finite point inside the mask ``select`` solves a few more windows (flagged
        invalid), which shifts the batched eigen-solves' vector lanes: the gradient then agrees
        to rounding (1 ulp measured)."""
        pts, valid = _bumpy_grid(dtype, nan)
        vp = torch.tensor([[0.5, 0.5, -3.0], [0.6, 0.4, -3.0]], dtype=dtype) if viewpoint else None
        up = torch.randn(pts.shape, generator=torch.Generator().manual_seed(1), dtype=dtype)
        sel = grid_window_select(valid, window, 6)
        gat = grid_window_gather(sel, tuple(valid.shape), window)

        def run(**kw):
            p = pts.clone().requires_grad_(True)
            n, ok = pca_normals_grid(p, valid, window, vp, 6, **kw)
            (n * up).sum().backward()
            return n.detach(), ok, p.grad

        ref, ref_sel = run(), run(select=sel)
        assert int(ref[1].sum()) > 30  # the test sees normals
        out = run(select=sel, gather=gat)
        for a, b, c in zip(out, ref_sel, ref, strict=True):
            assert torch.equal(a, b)
            if nan and a.is_floating_point():
                eps = torch.finfo(dtype).eps
                torch.testing.assert_close(
                    a, c, rtol=16 * eps, atol=16 * eps * float(c.abs().max())
                )
            else:
                assert torch.equal(a, c)

    def test_gradcheck(self):
        pts, valid = _bumpy_grid(torch.float64, False, B=1, H=6, W=7)
        sel = grid_window_select(valid, 3, 6)
        gat = grid_window_gather(sel, tuple(valid.shape), 3)
        pts = pts.requires_grad_(True)
        f = lambda p: pca_normals_grid(p, valid, min_valid=6, select=sel, gather=gat)[0]  # noqa: E731
        assert torch.autograd.gradcheck(f, (pts,))

    def test_bad_input(self):
        pts, valid = _bumpy_grid(torch.float64, False)
        sel = grid_window_select(valid, 3, 6)
        gat = grid_window_gather(sel, tuple(valid.shape), 3)
        with pytest.raises(ShapeError, match="gather.*select"):
            pca_normals_grid(pts, valid, min_valid=6, gather=gat)
        with pytest.raises(ShapeError, match="gather"):
            pca_normals_grid(pts, valid, window=5, min_valid=6, select=sel, gather=gat)
