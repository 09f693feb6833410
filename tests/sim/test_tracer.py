"""The tracer against closed forms: a glass sphere, a prism (TIR), a glass, a bare monitor."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.sim.helpers import camera, fronto_monitor, glass_ball, scene
from torchrecon.errors import ShapeError
from torchrecon.geometry.optics import fresnel_transmittance
from torchrecon.sim import (
    Ellipsoid,
    Glass,
    Sphere,
    TraceResult,
    TransparentObject,
    TriangleMesh,
    trace_rays,
)

F64 = torch.float64


def _trace(objects, o, d, monitor=None, tir="drop", absorption=None, max_bounces=8):
    monitor = monitor if monitor is not None else fronto_monitor(y=5.0, width_m=40, height_m=40)
    ior = torch.stack([ob.ior[0] for ob in objects]) if objects else torch.ones(0, dtype=F64)
    ab = (
        torch.stack([ob.absorption[:1] for ob in objects])
        if objects
        else torch.zeros(0, 1, dtype=F64)
    )
    return trace_rays(
        o,
        d,
        objects,
        [],
        monitor,
        ior=ior,
        absorption=ab,
        environment=torch.zeros(1, dtype=F64),
        tir=tir,
        max_bounces=max_bounces,
    )


class TestSphereClosedForm:
    """A ray parallel to the axis at impact parameter b through a sphere of radius R:
    incidence asin(b/R), refraction theta_t = asin(sin(theta_i)/n), a chord of 2 R cos(theta_t),
    the exit point at polar angle 2 theta_t - theta_i from the axis (the chord subtends
    pi - 2 theta_t at the centre), the exit direction deviated by 2 (theta_i - theta_t)."""

    R, n, alpha = 0.05, 1.5, 3.0

    def _rays(self, b):
        b = torch.as_tensor(b, dtype=F64)
        o = torch.stack([b, torch.zeros_like(b), torch.full_like(b, -1.0)], -1)
        d = torch.zeros_like(o)
        d[:, 2] = 1.0
        return o, d

    @pytest.mark.parametrize("b_frac", [0.0, 0.1, 0.35, 0.6, 0.85, 0.97])
    def test_exit_point_direction_weight(self, b_frac):
        R, n = self.R, self.n
        obj = TransparentObject(Sphere(torch.zeros(3), R), n, self.alpha)
        # monitor plane z = 5 facing -z viewers
        T = torch.eye(4, dtype=F64)
        T[:3, 3] = torch.tensor([0.0, 0.0, 5.0], dtype=F64)
        from torchrecon.sim import Monitor

        mon = Monitor(100, 100, 100.0, 100.0, T)
        o, d = self._rays([b_frac * R])
        r = _trace([obj], o, d, monitor=mon)
        ti = math.asin(b_frac)
        tt = math.asin(math.sin(ti) / n)
        entry = torch.tensor([R * math.sin(ti), 0.0, -R * math.cos(ti)], dtype=F64)
        phi = 2 * tt - ti
        exitp = torch.tensor([R * math.sin(phi), 0.0, R * math.cos(phi)], dtype=F64)
        dev = 2 * (ti - tt)
        dout = torch.tensor([-math.sin(dev), 0.0, math.cos(dev)], dtype=F64)
        torch.testing.assert_close(r.front_point[0], entry, atol=1e-12, rtol=0)
        torch.testing.assert_close(r.back_point[0], exitp, atol=1e-8, rtol=0)
        torch.testing.assert_close(r.final_dir[0], dout, atol=1e-8, rtol=0)
        torch.testing.assert_close(r.front_normal[0], entry / R, atol=1e-12, rtol=0)
        torch.testing.assert_close(r.back_normal[0], exitp / R, atol=1e-8, rtol=0)
        T1 = float(fresnel_transmittance(torch.tensor(math.cos(ti), dtype=F64), 1 / n))
        T2 = float(fresnel_transmittance(torch.tensor(math.cos(tt), dtype=F64), n))
        chord = 2 * R * math.cos(tt)
        expected = T1 * T2 * math.exp(-self.alpha * chord)
        assert float(r.weight[0, 0]) == pytest.approx(expected, rel=1e-9)
        assert int(r.n_interfaces[0]) == 2
        assert bool(r.on_monitor[0])
        # where the exit ray meets the monitor plane z = 5
        s = (5.0 - exitp[2]) / dout[2]
        hit = exitp + s * dout
        rc = mon.world_to_pixel(hit[None])[0]
        torch.testing.assert_close(r.monitor_rc[0], rc, atol=1e-6, rtol=0)

    def test_centre_pixel_rho(self):
        """rho through the centre = T_in T_out exp(-2 R alpha), normal incidence twice."""
        sc = scene([glass_ball(absorption=self.alpha)], cam=camera(width=9, height=9))
        r = sc.trace(dtype=F64)
        T0 = ((self.n - 1) / (self.n + 1)) ** 2
        expected = (1 - T0) ** 2 * math.exp(-2 * self.R * self.alpha)
        torch.testing.assert_close(
            r.rho()[4, 4], torch.full((3,), expected, dtype=F64), atol=1e-9, rtol=0
        )
        assert bool(r.hit[4, 4]) and int(r.n_interfaces[4, 4]) == 2

    def test_paraxial_magnification(self):
        """A ball lens has focal length f = n R / (2 (n - 1)) from its centre (principal planes
        at the centre). A camera at distance Lc looking through the centre at a monitor D behind
        it sees monitor heights y = u (Lc + D - D Lc / f) for small ray angles u."""
        R, n, Lc, D = self.R, self.n, 0.6, 0.2
        obj = TransparentObject(Sphere(torch.zeros(3), R), n, 0.0)
        from torchrecon.sim import Monitor

        T = torch.eye(4, dtype=F64)
        T[:3, 3] = torch.tensor([0.0, 0.0, D], dtype=F64)
        mon = Monitor(1000, 1000, 1.0, 1.0, T)
        u = torch.tensor([-2e-5, 2e-5], dtype=F64)  # third-order aberration ~ (u Lc / R)^2
        d = torch.stack([torch.sin(u), torch.zeros_like(u), torch.cos(u)], -1)
        o = torch.tensor([[0.0, 0.0, -Lc]], dtype=F64).expand(2, 3)
        r = _trace([obj], o, d, monitor=mon)
        x = mon.pixel_to_world(r.monitor_rc)[:, 0]
        slope = float((x[1] - x[0]) / (u[1] - u[0]))
        f = n * R / (2 * (n - 1))
        expected = Lc + D - D * Lc / f
        assert slope == pytest.approx(expected, rel=1e-6)
        assert expected < 0  # the image is inverted

    def test_scene_magnification_at_centre(self):
        """The same through Scene.trace: the screen-point slope at the image centre, in monitor
        pixels per camera pixel, against the paraxial formula."""
        W = 41
        cam = camera(width=W, height=W, fov_x=0.02, eye=(0.0, -0.6, 0.1))
        mon = fronto_monitor(n_rows=400, n_cols=400, width_m=0.4, height_m=0.4, y=0.2)
        r = scene([glass_ball()], cam=cam, monitor=mon).trace(dtype=F64)
        sp = r.screen_points()[..., 0, :]
        c = W // 2
        slope_px = float(sp[c, c + 1, 1] - sp[c, c - 1, 1]) / 2  # monitor cols per camera col
        fcam = float(cam.K[0, 0, 0])
        f = 1.5 * 0.05 / (2 * 0.5)
        Lc, D = 0.6, 0.2
        expected = (Lc + D - D * Lc / f) / fcam / (0.4 / 400)
        assert slope_px == pytest.approx(expected, rel=2e-4)


class TestTIR:
    """A right-angle glass prism: a ray entering a leg face at normal incidence meets the
    hypotenuse at 45 degrees, beyond the critical angle asin(1/1.5) = 41.8 degrees."""

    def _prism(self, a=0.1, h=0.05):
        import trimesh

        pts = np.array(
            [[0, -h, 0], [a, -h, 0], [0, -h, a], [0, h, 0], [a, h, 0], [0, h, a]], dtype=float
        )
        mesh = trimesh.convex.convex_hull(pts)
        return TransparentObject(TriangleMesh.from_trimesh(mesh, smooth=False), 1.5, 0.0)

    def _ray(self):
        o = torch.tensor([[0.025, 0.0, -0.5]], dtype=F64)
        d = torch.tensor([[0.0, 0.0, 1.0]], dtype=F64)
        return o, d

    def _monitor_at_minus_x(self):
        from torchrecon.sim import Monitor

        T = torch.eye(4, dtype=F64)
        # monitor at x = -1 facing +x viewers: +z of the monitor frame points along -x
        T[:3, 0] = torch.tensor([0.0, 1.0, 0.0], dtype=F64)
        T[:3, 1] = torch.tensor([0.0, 0.0, 1.0], dtype=F64)
        T[:3, 2] = torch.tensor([-1.0, 0.0, 0.0], dtype=F64)
        T[:3, 3] = torch.tensor([-1.0, 0.0, 0.0], dtype=F64)
        return Monitor(100, 100, 2.0, 2.0, T)

    def test_drop(self):
        o, d = self._ray()
        r = _trace([self._prism()], o, d, monitor=self._monitor_at_minus_x(), tir="drop")
        assert bool(r.tir[0]) and not bool(r.on_monitor[0])
        assert float(r.weight[0, 0]) == 0.0
        assert int(r.n_interfaces[0]) == 1

    def test_follow(self):
        o, d = self._ray()
        r = _trace([self._prism()], o, d, monitor=self._monitor_at_minus_x(), tir="follow")
        assert bool(r.tir[0]) and bool(r.on_monitor[0])
        torch.testing.assert_close(
            r.final_dir[0], torch.tensor([-1.0, 0.0, 0.0], dtype=F64), atol=1e-9, rtol=0
        )
        T0 = 1 - (0.5 / 2.5) ** 2
        assert float(r.weight[0, 0]) == pytest.approx(T0**2, rel=1e-9)
        assert int(r.n_interfaces[0]) == 2
        # the exit point is on the face x = 0 at the height of the hypotenuse hit
        torch.testing.assert_close(
            r.back_point[0], torch.tensor([0.0, 0.0, 0.075], dtype=F64), atol=1e-9, rtol=0
        )

    def test_bad_tir_mode(self):
        o, d = self._ray()
        with pytest.raises(ShapeError, match="tir"):
            _trace([self._prism()], o, d, tir="bounce")


class TestGlass:
    def test_four_walls_through_the_axis(self):
        """A horizontal ray through the axis of a drinking glass meets four walls at normal
        incidence: weight T0^4 exp(-2 alpha (R - Ri))."""
        R, Ri, alpha = 0.04, 0.036, 5.0
        g = Glass(torch.tensor([0.0, 0.0, 0.0]), torch.tensor([0.0, 0.0, 1.0]), R, Ri, 0.1, 0.01)
        obj = TransparentObject(g, 1.5, alpha)
        o = torch.tensor([[0.0, -1.0, 0.05]], dtype=F64)
        d = torch.tensor([[0.0, 1.0, 0.0]], dtype=F64)
        from torchrecon.sim import Monitor

        T = torch.eye(4, dtype=F64)
        T[:3, 1] = torch.tensor([0.0, 0.0, -1.0], dtype=F64)
        T[:3, 2] = torch.tensor([0.0, 1.0, 0.0], dtype=F64)
        T[:3, 3] = torch.tensor([0.0, 1.0, 0.05], dtype=F64)
        mon = Monitor(10, 10, 1.0, 1.0, T)
        r = _trace([obj], o, d, monitor=mon)
        T0 = 1 - 0.04
        assert int(r.n_interfaces[0]) == 4
        assert float(r.weight[0, 0]) == pytest.approx(T0**4 * math.exp(-2 * alpha * (R - Ri)))
        torch.testing.assert_close(
            r.front_point[0], torch.tensor([0.0, -R, 0.05], dtype=F64), atol=1e-12, rtol=0
        )
        torch.testing.assert_close(
            r.back_point[0], torch.tensor([0.0, R, 0.05], dtype=F64), atol=1e-12, rtol=0
        )
        torch.testing.assert_close(r.monitor_rc[0], torch.tensor([4.5, 4.5], dtype=F64))

    def test_through_the_bottom(self):
        """A vertical ray up the axis crosses the outer bottom and the inner bottom (2
        interfaces) then leaves through the open top."""
        g = Glass(torch.zeros(3), torch.tensor([0.0, 0.0, 1.0]), 0.04, 0.036, 0.1, 0.01)
        obj = TransparentObject(g, 1.5, 0.0)
        o = torch.tensor([[0.001, 0.0, -0.5]], dtype=F64)
        d = torch.tensor([[0.0, 0.0, 1.0]], dtype=F64)
        r = _trace([obj], o, d)
        assert int(r.n_interfaces[0]) == 2
        torch.testing.assert_close(
            r.back_point[0], torch.tensor([0.001, 0.0, 0.01], dtype=F64), atol=1e-12, rtol=0
        )


class TestMonitorOnly:
    def test_monitor_rc_is_the_projection(self):
        """With no object, the monitor point each pixel sees projects back onto that pixel."""
        cam = camera(width=32, height=24, eye=(0.01, -0.5, 0.12), target=(0.02, 0.2, 0.09))
        r = scene([], cam=cam).trace(dtype=F64)
        rc = r.monitor_rc[:, :, 0, 0]
        p = r.monitor.pixel_to_world(rc.reshape(1, -1, 2))
        uv, _ = cam.project(p)
        torch.testing.assert_close(uv.reshape(24, 32, 2), cam.pixel_grid(), atol=1e-9, rtol=0)
        assert bool(r.on_monitor.all())
        torch.testing.assert_close(r.rho(), torch.ones(24, 32, 3, dtype=F64))
        assert not bool(r.hit.any())
        assert float(r.object_mask.abs().max()) == 0.0
        assert float(r.depth.abs().max()) == 0.0

    def test_supersampling_is_centred(self):
        """Samples are centred on the pixel: on a fronto-parallel monitor (an affine map) the
        weight-averaged screen point of S = 9 samples equals the centre sample's."""
        cam = camera(width=20, height=16)
        r1 = scene([], cam=cam, supersample=1).trace(dtype=F64)
        r3 = scene([], cam=cam, supersample=3).trace(dtype=F64)
        assert r3.samples == 9
        torch.testing.assert_close(r3.screen_points(), r1.screen_points(), atol=1e-9, rtol=0)
        torch.testing.assert_close(r3.weight, torch.full_like(r3.weight, 1 / 9))
        # the samples spread over the pixel footprint
        spread = r3.monitor_rc[..., 1].amax(-1) - r3.monitor_rc[..., 1].amin(-1)
        step = r1.screen_points()[0, 1, 0, 1] - r1.screen_points()[0, 0, 0, 1]
        torch.testing.assert_close(spread[..., 0], torch.full_like(spread[..., 0], 2 / 3 * step))

    def test_outside_the_screen(self):
        """Pixels looking past the monitor see nothing: weight 0, not on the monitor."""
        mon = fronto_monitor(width_m=0.05, height_m=0.05)
        r = scene([], monitor=mon).trace(dtype=F64)
        on = r.on_monitor[..., 0, 0]
        assert 0 < float(on.double().mean()) < 1
        assert float(r.rho()[~on].abs().max()) == 0.0


class TestRender:
    @pytest.fixture(scope="class")
    @classmethod
    def result(cls) -> TraceResult:
        return scene(
            [glass_ball(absorption=2.0)], supersample=2, ambient=[0.01, 0.02, 0.03]
        ).trace()

    def test_render_equals_render_lines(self, result):
        g = torch.Generator().manual_seed(0)
        vals = torch.rand(3, result.monitor.n_rows, 3, generator=g)
        imgs = vals[:, :, None, :].expand(-1, -1, result.monitor.n_cols, -1)
        a = result.render(imgs)
        b = result.render_lines(vals, "row")
        torch.testing.assert_close(a, b, atol=1e-6, rtol=0)
        valc = torch.rand(2, result.monitor.n_cols, 3, generator=g)
        imgc = valc[:, None, :, :].expand(-1, result.monitor.n_rows, -1, -1)
        torch.testing.assert_close(
            result.render(imgc), result.render_lines(valc, "col"), atol=1e-6, rtol=0
        )

    def test_white_gives_ambient_plus_rho(self, result):
        white = torch.ones(result.monitor.n_rows, result.monitor.n_cols, 3)
        img = result.render(white)
        expected = (result.ambient + result.background + result.rho()).clamp(0, 1)
        torch.testing.assert_close(img, expected, atol=1e-6, rtol=0)
        black = result.render(torch.zeros_like(white))
        torch.testing.assert_close(black, (result.ambient + result.background).expand_as(black))

    def test_gamma(self, result):
        """Display value v emits v ** gamma."""
        v = 0.5
        img = result.render(torch.full((result.monitor.n_rows, result.monitor.n_cols, 3), v))
        expected = result.ambient + result.background + result.rho() * v**2.2
        torch.testing.assert_close(img, expected.clamp(0, 1), atol=1e-6, rtol=0)

    def test_line_transport_reproduces_render(self, result):
        idx, w = result.line_transport("col")
        g = torch.Generator().manual_seed(1)
        vals = torch.rand(result.monitor.n_cols, 3, generator=g)
        em = vals**2.2
        manual = (w * em[idx, torch.arange(3)[None, None, :, None]]).sum(-1)
        manual = manual + result.ambient + result.background
        torch.testing.assert_close(result.render_lines(vals, "col"), manual.clamp(0, 1))

    def test_noise_is_seeded(self, result):
        white = torch.full((result.monitor.n_rows, result.monitor.n_cols, 3), 0.5)
        a = result.render(white, 0.01, torch.Generator().manual_seed(3))
        b = result.render(white, 0.01, torch.Generator().manual_seed(3))
        c = result.render(white, 0.01, torch.Generator().manual_seed(4))
        assert torch.equal(a, b) and not torch.equal(a, c)
        std = float((a - result.render(white)).std())
        assert std == pytest.approx(0.01, rel=0.1)

    def test_bad_input(self, result):
        with pytest.raises(ShapeError, match="monitor_images"):
            result.render(torch.zeros(5, 5, 3))
        with pytest.raises(ShapeError, match="axis"):
            result.render_lines(torch.zeros(result.monitor.n_rows, 3), "diagonal")
        with pytest.raises(ShapeError, match="values"):
            result.render_lines(torch.zeros(result.monitor.n_rows + 1, 3), "row")

    def test_integer_images(self, result):
        img = torch.randint(
            0, 256, (result.monitor.n_rows, result.monitor.n_cols, 3), dtype=torch.uint8
        )
        torch.testing.assert_close(result.render(img), result.render(img.float() / 255))
        with pytest.raises(ShapeError, match="int32"):
            result.render(img.to(torch.int32))

    def test_batched_shapes(self, result):
        imgs = torch.rand(4, result.monitor.n_rows, result.monitor.n_cols, 3)
        out = result.render(imgs)
        assert out.shape == (4, result.height, result.width, 3)
        torch.testing.assert_close(out[2], result.render(imgs[2]))


class TestDtypeDevice:
    def test_trace_follows_dtype_device(self, dtype, device):
        r = scene([glass_ball()], cam=camera(width=12, height=10)).trace(dtype=dtype, device=device)
        for name in ("monitor_rc", "weight", "background", "depth", "front_point", "monitor_dir"):
            t = getattr(r, name)
            assert t.dtype == dtype and t.device.type == device.type, name
        assert r.hit.dtype == torch.bool and r.n_interfaces.dtype == torch.long
        assert bool(torch.isfinite(r.depth).all())

    def test_float32_matches_float64(self):
        sc = scene([glass_ball()], cam=camera(width=40, height=32))
        a = sc.trace(dtype=torch.float32).screen_points().double()
        b = sc.trace(dtype=F64).screen_points()
        err = (a - b).abs().amax(-1)
        # a few rim pixels may differ; everywhere else within 0.01 monitor pixels
        assert float((err < 0.01).double().mean()) > 0.99


class TestDispersion:
    def test_per_channel_ior(self):
        obj = TransparentObject(Sphere(torch.tensor([0.0, 0.0, 0.1]), 0.05), [1.45, 1.5, 1.6], 0.0)
        r = scene([obj], cam=camera(width=24, height=20)).trace(dtype=F64)
        sp = r.screen_points()
        inside = r.hit & (r.rho() > 0).all(-1)
        d01 = (sp[..., 0, :] - sp[..., 1, :]).norm(dim=-1)[inside]
        assert float(d01.max()) > 0.5  # channels land at different monitor points
        r_same = scene([glass_ball()], cam=camera(width=24, height=20)).trace(dtype=F64)
        torch.testing.assert_close(r_same.screen_points()[..., 1, :], sp[..., 1, :])


def _monitor_ahead(direction, distance=5.0, size=40.0):
    """A big monitor ``distance`` ahead along ``direction``, facing rays that travel along it."""
    from torchrecon.sim import Monitor

    z = torch.nn.functional.normalize(torch.tensor(direction, dtype=F64), dim=0)
    helper = torch.tensor([0.0, 1.0, 0.0], dtype=F64)
    if abs(float(z @ helper)) > 0.9:
        helper = torch.tensor([1.0, 0.0, 0.0], dtype=F64)
    x = torch.nn.functional.normalize(torch.linalg.cross(helper, z), dim=0)
    y = torch.linalg.cross(z, x)
    T = torch.eye(4, dtype=F64)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, distance * z
    return Monitor(100, 100, size, size, T)


class TestSeveralCrossings:
    def test_two_spheres_in_line(self):
        """Through the centres of two spheres: four normal-incidence interfaces, T0^4."""
        a = TransparentObject(Sphere(torch.tensor([0.0, 0.0, 0.0]), 0.02), 1.5, 0.0)
        b = TransparentObject(Sphere(torch.tensor([0.0, 0.0, 0.1]), 0.03), 1.5, 0.0)
        o = torch.tensor([[0.0, 0.0, -1.0]], dtype=F64)
        d = torch.tensor([[0.0, 0.0, 1.0]], dtype=F64)
        r = _trace([a, b], o, d, monitor=_monitor_ahead([0.0, 0.0, 1.0]))
        assert int(r.n_interfaces[0]) == 4
        assert float(r.weight[0, 0]) == pytest.approx(0.96**4, rel=1e-12)
        torch.testing.assert_close(
            r.front_point[0], torch.tensor([0.0, 0.0, -0.02], dtype=F64), atol=1e-12, rtol=0
        )
        torch.testing.assert_close(
            r.back_point[0], torch.tensor([0.0, 0.0, 0.13], dtype=F64), atol=1e-8, rtol=0
        )

    def test_torus_mesh(self):
        """A non-convex mesh: a ray in the plane of a torus through its hole crosses the tube
        twice (four interfaces), at near-normal incidence."""
        import trimesh

        mesh = trimesh.creation.torus(
            major_radius=0.05, minor_radius=0.015, major_sections=96, minor_sections=48
        )
        obj = TransparentObject(TriangleMesh.from_trimesh(mesh), 1.5, 0.0)
        o = torch.tensor([[-1.0, 0.0, 0.0]], dtype=F64)
        d = torch.tensor([[1.0, 0.0, 0.0]], dtype=F64)
        r = _trace([obj], o, d, monitor=_monitor_ahead([1.0, 0.0, 0.0]))
        assert int(r.n_interfaces[0]) == 4
        assert float(r.weight[0, 0]) == pytest.approx(0.96**4, rel=1e-3)
        torch.testing.assert_close(r.final_dir[0], d[0], atol=1e-3, rtol=0)
        assert float(r.front_point[0, 0]) == pytest.approx(-0.065, abs=2e-4)
        assert float(r.back_point[0, 0]) == pytest.approx(0.065, abs=2e-4)


class TestOpaque:
    def test_table_and_environment(self):
        """Pixels that see the table record its colour; rays that escape record the
        environment; both go to ``background``, never to the monitor weights."""
        from torchrecon.sim import OpaqueObject, Plane

        table = OpaqueObject(Plane(torch.zeros(3), torch.tensor([0.0, 0.0, 1.0])), [0.3, 0.2, 0.1])
        mon = fronto_monitor(width_m=0.1, height_m=0.1, z=0.15)
        cam = camera(width=30, height=30, fov_x=0.6, eye=(0.0, -0.6, 0.1), target=(0.0, 0.0, 0.05))
        sc = scene([], cam=cam, monitor=mon, environment=[0.0, 0.0, 0.5])
        sc.opaque = [table]
        r = sc.trace(dtype=F64)
        on = r.on_monitor[..., 0, 0]
        _, dd = cam.pixel_rays(None)
        down = dd[0, :, :, 0, 2] < 0
        sees_table = down & ~on  # the monitor hides the table only where it is seen
        assert bool(sees_table.any()) and bool(on.any()) and bool((~sees_table & ~on).any())
        torch.testing.assert_close(
            r.background[sees_table],
            torch.tensor([0.3, 0.2, 0.1], dtype=F64).expand(int(sees_table.sum()), 3),
        )
        assert not bool((on & sees_table).any())
        rest = ~sees_table & ~on
        assert (
            float((r.background[rest] - torch.tensor([0.0, 0.0, 0.5], dtype=F64)).abs().max())
            == 0.0
        )
        torch.testing.assert_close(r.rho()[~on], torch.zeros_like(r.rho()[~on]))


class TestSnellProperty:
    @settings(max_examples=25, deadline=None)
    @given(
        seed=st.integers(0, 10_000),
        radii=st.tuples(st.floats(0.02, 0.08), st.floats(0.02, 0.08), st.floats(0.02, 0.08)),
        n=st.floats(1.1, 2.0),
    )
    def test_snell_at_both_surfaces(self, seed, radii, n):
        """Through a convex ellipsoid (two crossings) the inside segment runs from the front to
        the back point, and refracting the camera ray at the front normal, then that segment at
        the back normal, reproduces it and the final direction (Snell's law, both interfaces)."""
        from torchrecon.geometry.optics import refract
        from torchrecon.geometry.transforms import axis_angle_to_matrix

        g = torch.Generator().manual_seed(seed)
        R = axis_angle_to_matrix(torch.randn(3, generator=g, dtype=F64))
        obj = TransparentObject(Ellipsoid(torch.zeros(3), torch.tensor(radii), R), n, 0.0)
        o = torch.tensor([[0.0, 0.0, -1.0]], dtype=F64).expand(64, 3)
        aim = (torch.rand(64, 3, generator=g, dtype=F64) - 0.5) * 0.1
        d = torch.nn.functional.normalize(aim - o, dim=-1)
        r = _trace([obj], o, d, monitor=_monitor_ahead([0.0, 0.0, 1.0], size=1000.0))
        ok = (r.n_interfaces == 2) & ~r.tir
        if not bool(ok.any()):
            return
        inner = torch.nn.functional.normalize(r.back_point - r.front_point, dim=-1)[ok]
        t1, _ = refract(d[ok], r.front_normal[ok], 1.0 / n)
        torch.testing.assert_close(t1, inner, atol=1e-7, rtol=0)
        t2, _ = refract(inner, r.back_normal[ok], n)
        torch.testing.assert_close(t2, r.final_dir[ok], atol=1e-7, rtol=0)


class TestTraceResultIsATensorDataclass:
    """``TraceResult`` crops, moves and concatenates through the fields, as every typed result."""

    def test_crop_to_and_cat(self):
        r = scene([glass_ball()]).trace(dtype=torch.float32)
        H, W = r.height, r.width
        assert r.shape == (H, W)
        top, bottom = r[: H // 2], r[H // 2 :]
        assert top.weight.shape == (H // 2, W, r.channels, r.samples)
        assert torch.equal(top.ambient, r.ambient) and top.camera is r.camera
        back = type(r).cat([top, bottom], 0)
        for name in ("monitor_rc", "weight", "hit", "front_point", "n_interfaces"):
            assert torch.equal(getattr(back, name), getattr(r, name)), name
        r64 = r.to(dtype=torch.float64)
        assert r64.weight.dtype == torch.float64 and r64.hit.dtype == torch.bool
        assert r64.n_interfaces.dtype == r.n_interfaces.dtype
        torch.testing.assert_close(r64.screen_points().float(), r.screen_points())
        crop = r[H // 2 - 2 : H // 2 + 2, W // 2 - 2 : W // 2 + 2]
        torch.testing.assert_close(
            crop.rho(), r.rho()[H // 2 - 2 : H // 2 + 2, W // 2 - 2 : W // 2 + 2]
        )
