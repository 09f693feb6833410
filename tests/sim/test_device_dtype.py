"""Virtual-lab ops across devices, dtypes and batches: ray-shape intersection and ``trace_rays``."""

from __future__ import annotations

import math

import pytest
import torch

from tests.op_testing import OpTester, assert_close, assert_follows
from tests.sim.helpers import fronto_monitor, glass_ball
from torchrecon.sim import (
    Box,
    Ellipsoid,
    Glass,
    Plane,
    Sphere,
    TriangleMesh,
    bumpy_blob,
    trace_rays,
)
from torchrecon.sim.shapes import HAS_EMBREE

F64 = torch.float64


def rays_at(target, n: int, seed: int, spread: float = 0.04, dist: float = 0.5):
    """``n`` rays from a sphere of radius ``dist`` around ``target``, aimed near it (float64)."""
    g = torch.Generator().manual_seed(seed)
    t = torch.tensor(target, dtype=F64)
    o = torch.nn.functional.normalize(torch.randn(n, 3, generator=g, dtype=F64), dim=-1) * dist + t
    aim = t + spread * (2 * torch.rand(n, 3, generator=g, dtype=F64) - 1)
    return o, torch.nn.functional.normalize(aim - o, dim=-1)


# ---------------------------------------------------------------------------- intersection
class _IntersectTester(OpTester):
    """``shape.intersect(origins, dirs)``: per-ray, so a batch equals its single rays."""

    shape = None
    batch_dims = (0, 0)
    batch_size = 5
    target = (0.0, 0.0, 0.0)

    def op(self, origins, dirs):
        return self.shape.intersect(origins, dirs)

    def inputs(self, batch, device, dtype):
        o, d = rays_at(self.target, batch, seed=7)
        return o.to(device, dtype), d.to(device, dtype)

    def expected_shapes(self, batch):
        return [(batch,), (batch, 3), (batch,)]

    def test_hits_agree_across_dtypes(self, device):
        o, d = self.inputs(16, device, F64)
        t64, n64, h64 = self.op(o, d)
        t32, n32, h32 = self.op(o.float(), d.float())
        assert bool(h64.any()), "the test rays should hit the shape"
        assert torch.equal(h32, h64)
        assert_close(t32.double()[h64], t64[h64], rtol=0.0, atol=1e-5)
        assert_close(n32.double()[h64], n64[h64], rtol=0.0, atol=1e-3)


SHAPES = {
    "Sphere": lambda: Sphere(torch.zeros(3), 0.05),
    "Ellipsoid": lambda: Ellipsoid(torch.zeros(3), torch.tensor([0.05, 0.03, 0.04])),
    "Plane": lambda: Plane(torch.zeros(3), torch.tensor([0.0, 0.0, 1.0])),
    "Box": lambda: Box(torch.zeros(3), torch.tensor([0.03, 0.04, 0.05])),
    "Glass": lambda: Glass(
        torch.tensor([0.0, 0.0, -0.04]), torch.tensor([0.0, 0.0, 1.0]), 0.03, 0.027, 0.08, 0.006
    ),
    "MeshTorch": lambda: TriangleMesh.from_trimesh(
        bumpy_blob(subdivisions=2).to_trimesh(), backend="torch"
    ),
}
if HAS_EMBREE:
    SHAPES["MeshEmbree"] = lambda: TriangleMesh.from_trimesh(
        bumpy_blob(subdivisions=2).to_trimesh(), backend="embree"
    )

for _name, _make in SHAPES.items():
    _cls = type(f"TestIntersect{_name}", (_IntersectTester,), {"shape": _make()})
    globals()[_cls.__name__] = _cls
del _name, _make, _cls


class TestIntersectSphereGradients(_IntersectTester):
    """The analytic sphere hit is differentiable in the rays (where they hit)."""

    shape = Sphere(torch.zeros(3), 0.05)
    batch_size = 2
    differentiable = True
    gradcheck_kwargs = {"atol": 1e-6}

    def inputs(self, batch, device, dtype):
        o = torch.tensor([[0.0, -0.5, 0.01], [0.02, -0.5, -0.01]], dtype=F64)[:batch]
        d = torch.nn.functional.normalize(
            torch.tensor([[0.0, 1.0, 0.0], [-0.01, 1.0, 0.02]], dtype=F64), dim=-1
        )[:batch]
        return o.to(device, dtype), d.to(device, dtype)

    def test_known_hit(self, device, dtype):
        o = torch.tensor([[0.0, -0.5, 0.0]], dtype=dtype, device=device)
        d = torch.tensor([[0.0, 1.0, 0.0]], dtype=dtype, device=device)
        t, n, hit = self.op(o, d)
        assert_close(t, torch.tensor([0.45], dtype=dtype, device=device))
        assert_close(n, torch.tensor([[0.0, -1.0, 0.0]], dtype=dtype, device=device))
        assert bool(hit.all())

    # the dtype agreement of sphere hits is the sphere tester's (same op, other inputs)
    test_hits_agree_across_dtypes = None


# ---------------------------------------------------------------------------- trace_rays
def _trace(origins, dirs, obj=None, tir="drop"):
    obj = obj if obj is not None else glass_ball()
    dt = origins.dtype
    return trace_rays(
        origins,
        dirs,
        [obj],
        [],
        fronto_monitor(),
        ior=obj.ior[:1].to(dt),
        absorption=obj.absorption[None, :1].to(dt),
        environment=torch.zeros(1, dtype=dt),
        tir=tir,
    )


class TestTraceRays(OpTester):
    """Rays from the camera position through a glass ball onto the monitor."""

    batch_dims = (0, 0)
    batch_size = 4

    def op(self, origins, dirs):
        return _trace(origins, dirs)

    def inputs(self, batch, device, dtype):
        g = self.generator(8)
        o = torch.tensor([0.0, -0.6, 0.1], dtype=F64).expand(batch, 3)
        aim = torch.tensor([0.0, 0.0, 0.1], dtype=F64) + 0.03 * (
            2 * torch.rand(batch, 3, generator=g, dtype=F64) - 1
        )
        d = torch.nn.functional.normalize(aim - o, dim=-1)
        return o.to(device, dtype), d.to(device, dtype)

    def expected_shapes(self, batch):
        # monitor_rc, on_monitor, weight, background, first_hit_object, first_t, front_point,
        # front_normal, back_point, back_normal, final_dir, n_interfaces, tir
        return [(batch, 2), (batch,), (batch, 1), (batch, 1), (batch,), (batch,), (batch, 3),
                (batch, 3), (batch, 3), (batch, 3), (batch, 3), (batch,), (batch,)]  # fmt: skip

    def test_every_field_follows_the_rays(self, device, dtype):
        r = self.op(*self.inputs(4, device, dtype))
        assert_follows(r, device, dtype)
        assert r.on_monitor.dtype == torch.bool and r.n_interfaces.dtype == torch.long
        assert bool(r.first_hit_object.all())

    def test_central_ray_closed_form(self, device, dtype):
        """Through the centre: straight on, two normal-incidence interfaces, weight T0^2."""
        o = torch.tensor([[0.0, -0.6, 0.1]], dtype=dtype, device=device)
        d = torch.tensor([[0.0, 1.0, 0.0]], dtype=dtype, device=device)
        r = self.op(o, d)
        t0 = 1.0 - ((1.5 - 1.0) / (1.5 + 1.0)) ** 2
        mon = fronto_monitor()
        rc = mon.world_to_pixel(torch.tensor([[0.0, 0.2, 0.1]], dtype=F64))
        assert int(r.n_interfaces[0]) == 2 and bool(r.on_monitor[0]) and not bool(r.tir[0])
        assert_close(
            r.weight, torch.full((1, 1), t0**2, dtype=dtype, device=device), rtol=1e-6, atol=0.0
        )
        assert_close(r.monitor_rc.cpu().double(), rc, rtol=0.0, atol=1e-4)
        assert_close(
            r.first_t, torch.tensor([0.55], dtype=dtype, device=device), rtol=1e-6, atol=0.0
        )
        assert_close(
            r.front_point.cpu().double(),
            torch.tensor([[0.0, -0.05, 0.1]], dtype=F64),
            rtol=0.0,
            atol=1e-5,
        )
        assert_close(
            r.back_point.cpu().double(),
            torch.tensor([[0.0, 0.05, 0.1]], dtype=F64),
            rtol=0.0,
            atol=1e-5,
        )
        assert_close(r.final_dir, d)

    def test_refraction_obeys_snell_at_the_entry(self, dtype):
        """An off-axis ray: the direction inside satisfies sin(i) = n sin(t) at the front point."""
        b = 0.02  # impact parameter
        o = torch.tensor([[b, -0.6, 0.1]], dtype=dtype)
        d = torch.tensor([[0.0, 1.0, 0.0]], dtype=dtype)
        r = self.op(o, d)
        theta_i = math.asin(b / 0.05)
        theta_t = math.asin(math.sin(theta_i) / 1.5)
        chord = float((r.back_point - r.front_point).norm())
        assert chord == pytest.approx(2 * 0.05 * math.cos(theta_t), rel=1e-5)
        # leaving the sphere the ray is turned by 2 (theta_i - theta_t) in total
        turn = math.acos(float(r.final_dir[0, 1].clamp(-1, 1)))
        assert turn == pytest.approx(2 * (theta_i - theta_t), rel=1e-4)

    def test_follow_tir_keeps_the_dtype(self, device, dtype):
        o, d = self.inputs(3, device, dtype)
        r = _trace(o, d, tir="follow")
        assert_follows(r, device, dtype)
