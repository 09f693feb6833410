"""Ray-shape intersection: hits lie on the surface, normals are unit and outward, t > eps."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrecon.errors import ShapeError
from torchrecon.geometry.transforms import axis_angle_to_matrix
from torchrecon.sim import shapes as S

F64 = torch.float64
SETTINGS = settings(max_examples=40, deadline=None)


def _random_rays(n, seed, target=(0.0, 0.0, 0.0), spread=0.08, dist=1.0, dtype=F64):
    g = torch.Generator().manual_seed(seed)
    o = torch.randn(n, 3, generator=g, dtype=dtype)
    o = o / o.norm(dim=-1, keepdim=True) * dist + torch.tensor(target, dtype=dtype)
    aim = torch.tensor(target, dtype=dtype) + spread * (
        2 * torch.rand(n, 3, generator=g, dtype=dtype) - 1
    )
    d = torch.nn.functional.normalize(aim - o, dim=-1)
    return o, d


class TestSphere:
    def test_known_hit(self, dtype, device):
        s = S.Sphere(torch.tensor([0.0, 0.0, 1.0]), 0.5)
        o = torch.tensor(
            [[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 2.0, 0.0]], dtype=dtype, device=device
        )
        d = torch.tensor(
            [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=dtype, device=device
        )
        t, n, hit = s.intersect(o, d)
        assert t.dtype == dtype and t.device.type == device.type
        assert hit.tolist() == [True, True, False]
        torch.testing.assert_close(t[:2].cpu(), torch.tensor([0.5, 0.5], dtype=dtype))
        torch.testing.assert_close(n[0].cpu(), torch.tensor([0.0, 0.0, -1.0], dtype=dtype))
        torch.testing.assert_close(n[1].cpu(), torch.tensor([1.0, 0.0, 0.0], dtype=dtype))
        assert math.isinf(float(t[2])) and float(n[2].abs().sum()) == 0

    @SETTINGS
    @given(seed=st.integers(0, 10_000), r=st.floats(0.01, 0.3))
    def test_on_surface_outward(self, seed, r):
        s = S.Sphere(torch.tensor([0.1, -0.2, 0.3]), r)
        o, d = _random_rays(64, seed, target=(0.1, -0.2, 0.3), spread=1.2 * r)
        t, n, hit = s.intersect(o, d)
        p = o + t[:, None] * d
        c = torch.tensor([0.1, -0.2, 0.3], dtype=F64)
        torch.testing.assert_close(
            (p[hit] - c).norm(dim=-1), torch.full((int(hit.sum()),), r, dtype=F64)
        )
        assert bool(((n[hit] * d[hit]).sum(-1) < 0).all())  # from outside: entering
        # analytic miss condition: distance of the line from the centre > r
        q = (c - o) - ((c - o) * d).sum(-1, keepdim=True) * d
        assert torch.equal(hit, q.norm(dim=-1) <= r)

    def test_from_inside_takes_far_root(self):
        s = S.Sphere(torch.zeros(3), 1.0)
        o = torch.zeros(1, 3, dtype=F64)
        d = torch.tensor([[0.0, 1.0, 0.0]], dtype=F64)
        t, n, hit = s.intersect(o, d)
        assert float(t[0]) == pytest.approx(1.0)
        assert float((n[0] * d[0]).sum()) > 0  # leaving

    def test_bad_input(self):
        with pytest.raises(ShapeError, match="radius"):
            S.Sphere(torch.zeros(3), -1.0)
        with pytest.raises(ShapeError, match="origins"):
            S.Sphere(torch.zeros(3), 1.0).intersect(torch.zeros(4, 2), torch.zeros(4, 2))


class TestEllipsoid:
    @SETTINGS
    @given(seed=st.integers(0, 10_000))
    def test_on_surface_with_gradient_normal(self, seed):
        R = axis_angle_to_matrix(torch.tensor([0.3, -0.5, 0.2], dtype=F64))
        radii = torch.tensor([0.05, 0.03, 0.08], dtype=F64)
        c = torch.tensor([0.0, 0.1, 0.2], dtype=F64)
        e = S.Ellipsoid(c, radii, R)
        o, d = _random_rays(64, seed, target=tuple(c.tolist()), spread=0.08)
        t, n, hit = e.intersect(o, d)
        assert bool(hit.any())
        pl = ((o + t[:, None] * d)[hit] - c) @ R / radii
        torch.testing.assert_close(pl.norm(dim=-1), torch.ones(int(hit.sum()), dtype=F64))
        # gradient of |R^T (p - c) / radii|^2 is R (x / radii^2) with x = pl * radii
        grad = torch.nn.functional.normalize((pl / radii) @ R.T, dim=-1)
        torch.testing.assert_close(n[hit], grad)

    def test_sphere_special_case(self):
        e = S.Ellipsoid(torch.zeros(3), torch.full((3,), 0.2))
        s = S.Sphere(torch.zeros(3), 0.2)
        o, d = _random_rays(200, 3, spread=0.3)
        te, ne, he = e.intersect(o, d)
        ts, ns, hs = s.intersect(o, d)
        assert torch.equal(he, hs)
        torch.testing.assert_close(te[he], ts[hs])
        torch.testing.assert_close(ne, ns, atol=1e-6, rtol=0)


class TestBoxPlane:
    def test_box_known(self):
        b = S.Box(torch.zeros(3), torch.tensor([1.0, 2.0, 3.0]))
        o = torch.tensor([[-5.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 5.0, 0.0]], dtype=F64)
        d = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]], dtype=F64)
        t, n, hit = b.intersect(o, d)
        assert hit.tolist() == [True, True, False]
        assert t[:2].tolist() == [4.0, 3.0]
        assert n[0].tolist() == [-1.0, 0.0, 0.0] and n[1].tolist() == [0.0, 0.0, 1.0]

    def test_plane_known(self):
        p = S.Plane(torch.zeros(3), torch.tensor([0.0, 0.0, 2.0]))
        o = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]], dtype=F64)
        d = torch.tensor([[0.0, 0.6, -0.8], [0.0, 0.0, 1.0]], dtype=F64)
        t, n, hit = p.intersect(o, d)
        assert hit.tolist() == [True, False]
        assert float(t[0]) == pytest.approx(1.25)
        assert n[0].tolist() == [0.0, 0.0, 1.0]


class TestGlass:
    def test_bad_dimensions(self):
        with pytest.raises(ShapeError, match="inner_radius"):
            S.Glass(torch.zeros(3), torch.tensor([0.0, 0.0, 1.0]), 0.03, 0.04, 0.1, 0.01)
        with pytest.raises(ShapeError, match="bottom"):
            S.Glass(torch.zeros(3), torch.tensor([0.0, 0.0, 1.0]), 0.04, 0.03, 0.1, 0.2)

    @SETTINGS
    @given(seed=st.integers(0, 10_000))
    def test_hits_on_the_solid_boundary(self, seed):
        """Every hit point is on the boundary of the solid: a tiny step along -n is inside, a
        tiny step along +n outside."""
        g = S.Glass(torch.zeros(3), torch.tensor([0.0, 0.0, 1.0]), 0.04, 0.035, 0.1, 0.01)
        o, d = _random_rays(128, seed, target=(0.0, 0.0, 0.05), spread=0.06, dist=0.5)

        def inside(p):
            r = p[:, :2].norm(dim=-1)
            z = p[:, 2]
            wall = (r >= 0.035) & (r <= 0.04) & (z >= 0) & (z <= 0.1)
            base = (r <= 0.04) & (z >= 0) & (z <= 0.01)
            return wall | base

        t, n, hit = g.intersect(o, d)
        p = (o + t[:, None] * d)[hit]
        assert bool(inside(p - 1e-7 * n[hit]).all())
        assert not bool(inside(p + 1e-7 * n[hit]).any())


class TestTriangleMesh:
    @pytest.fixture(scope="class")
    @classmethod
    def blob(cls):
        return S.bumpy_blob(radius=0.05, amplitude=0.3, subdivisions=3, seed=1)

    def test_blob_is_deterministic_and_watertight(self, blob):
        again = S.bumpy_blob(radius=0.05, amplitude=0.3, subdivisions=3, seed=1)
        assert torch.equal(blob.vertices, again.vertices)
        assert blob.to_trimesh().is_watertight
        assert blob.to_trimesh().volume > 0  # outward winding
        other = S.bumpy_blob(radius=0.05, amplitude=0.3, subdivisions=3, seed=2)
        assert not torch.equal(blob.vertices, other.vertices)

    def test_torus_knot_faces(self):
        k = S.torus_knot(n_u=64, n_v=8)
        assert k.n_faces == 2 * 64 * 8
        assert k.to_trimesh().is_watertight

    @pytest.mark.skipif(not S.HAS_EMBREE, reason="embreex is not installed")
    def test_embree_matches_torch(self, blob):
        emb = S.TriangleMesh(blob.vertices, blob.faces, backend="embree")
        tor = S.TriangleMesh(blob.vertices, blob.faces, backend="torch")
        o, d = _random_rays(3000, 5, spread=0.07, dist=0.4)
        te, ne, he = emb.intersect(o, d)
        tt, nt, ht = tor.intersect(o, d)
        agree = he == ht
        assert float(agree.double().mean()) > 0.998  # float32 Embree may differ on edges
        both = he & ht
        close = (te[both] - tt[both]).abs() < 1e-9
        assert float(close.double().mean()) > 0.998

    def test_mesh_sphere_approximates_sphere(self):
        import trimesh

        m = S.TriangleMesh.from_trimesh(
            trimesh.creation.icosphere(subdivisions=4, radius=0.1), backend="torch"
        )
        s = S.Sphere(torch.zeros(3), 0.1)
        o, d = _random_rays(500, 7, spread=0.06)
        tm, nm, hm = m.intersect(o, d)
        ts, ns, hs = s.intersect(o, d)
        both = hm & hs
        assert float(both.double().sum()) > 400
        assert float((tm[both] - ts[both]).abs().max()) < 0.1 * 0.002  # sagitta of the facets
        ang = torch.rad2deg(torch.acos((nm[both] * ns[both]).sum(-1).clamp(-1, 1)))
        assert float(ang.max()) < 1.0  # smooth (interpolated) normals

    def test_normal_orientation_from_inside(self, blob):
        o = torch.tensor([[0.0, 0.0, 0.0]], dtype=F64).expand(50, 3)
        _, d = _random_rays(50, 2, spread=0.0)
        d = -d
        t, n, hit = blob.intersect(o, d)
        assert bool(hit.all())
        assert bool(((n * d).sum(-1) > 0).all())  # leaving the solid

    def test_bad_faces(self):
        with pytest.raises(ShapeError, match="faces"):
            S.TriangleMesh(torch.zeros(3, 3), torch.tensor([[0, 1, 5]]))
        with pytest.raises(ShapeError, match="backend"):
            S.TriangleMesh(torch.zeros(3, 3), torch.tensor([[0, 1, 2]]), backend="optix")
