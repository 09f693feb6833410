"""Optics: refract, reflect, Fresnel transmittance, Snell normal, face_against."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrecon.errors import ShapeError
from torchrecon.geometry.optics import (
    face_against,
    fresnel_transmittance,
    reflect,
    refract,
    snell_normal,
)

SETTINGS = settings(max_examples=60, deadline=None)


def _unit(v: torch.Tensor) -> torch.Tensor:
    return v / v.norm(dim=-1, keepdim=True)


def _dir_at(theta: float, phi: float = 0.0, dtype=torch.float64) -> torch.Tensor:
    """Direction travelling toward -z at angle ``theta`` from the -z axis (normal +z)."""
    return torch.tensor(
        [math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), -math.cos(theta)],
        dtype=dtype,
    )


vec3 = st.tuples(*[st.floats(-1.0, 1.0, allow_nan=False) for _ in range(3)]).filter(
    lambda v: sum(x * x for x in v) > 0.05
)


def _random_pair(seed: int, n: int, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    d = _unit(torch.randn(n, 3, generator=g, dtype=dtype))
    nrm = _unit(torch.randn(n, 3, generator=g, dtype=dtype))
    return d, nrm


class TestFaceAgainst:
    def test_flips_only_facing_normals(self):
        d = torch.tensor([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])
        n = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
        out = face_against(n, d)
        assert torch.equal(out, torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]))


class TestReflect:
    def test_known_answer(self):
        d = _dir_at(math.radians(30))
        r = reflect(d, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
        expected = torch.tensor([math.sin(math.radians(30)), 0.0, math.cos(math.radians(30))])
        torch.testing.assert_close(r, expected.double())

    def test_either_normal_orientation(self):
        d, n = _random_pair(0, 20)
        torch.testing.assert_close(reflect(d, n), reflect(d, -n))

    def test_bad_input(self):
        with pytest.raises(ShapeError, match="d:"):
            reflect(torch.zeros(4, 2), torch.zeros(4, 3))


class TestRefract:
    def test_shapes_and_unit_length(self, device, dtype):
        g = torch.Generator().manual_seed(1)
        d = _unit(torch.randn(2, 5, 3, generator=g)).to(device, dtype)
        n = _unit(torch.randn(2, 5, 3, generator=g)).to(device, dtype)
        t, tir = refract(d, n, 1 / 1.5)
        assert t.shape == (2, 5, 3) and tir.shape == (2, 5)
        assert t.dtype == dtype and t.device.type == device.type and tir.dtype == torch.bool
        torch.testing.assert_close(t.norm(dim=-1), torch.ones(2, 5, device=device, dtype=dtype))

    @pytest.mark.parametrize("eta", [1 / 1.5, 1.0, 1.5, 1.33])
    def test_normal_incidence_goes_straight(self, eta):
        d = torch.tensor([[0.0, 0.0, -1.0]], dtype=torch.float64)
        for n in (torch.tensor([[0.0, 0.0, 1.0]]), torch.tensor([[0.0, 0.0, -1.0]])):
            t, tir = refract(d, n.double(), eta)
            torch.testing.assert_close(t, d)
            assert not tir.any()

    def test_hand_computed_45_degrees_air_to_glass(self):
        d = _dir_at(math.radians(45))
        t, tir = refract(d, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64), 1 / 1.5)
        sin_t = math.sin(math.radians(45)) / 1.5  # 0.4714
        expected = torch.tensor([sin_t, 0.0, -math.sqrt(1 - sin_t**2)], dtype=torch.float64)
        torch.testing.assert_close(t, expected)
        assert not bool(tir)

    def test_total_internal_reflection_gives_mirror(self):
        d = _dir_at(math.radians(60))  # glass -> air, critical angle 41.8 degrees
        n = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
        t, tir = refract(d, n, 1.5)
        assert bool(tir)
        torch.testing.assert_close(t, reflect(d, n))

    def test_eta_one_is_identity(self):
        d, n = _random_pair(2, 50)
        t, tir = refract(d, n, 1.0)
        torch.testing.assert_close(t, d)
        assert not tir.any()

    def test_grazing_incidence_is_finite(self):
        d = torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64)  # perpendicular to the normal
        n = torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)
        t, tir = refract(d, n, 1 / 1.5)
        # sin_t = 1/1.5: the critical angle of the reverse path
        assert torch.isfinite(t).all() and not tir.any()
        torch.testing.assert_close(t[0, 0], torch.tensor(1 / 1.5, dtype=torch.float64))

    def test_gradient_finite_at_critical_angle(self):
        eta = 1.5
        s = 1 / eta
        d = torch.tensor([[s, 0.0, -math.sqrt(1 - s * s)]], dtype=torch.float64, requires_grad=True)
        t, _ = refract(d, torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64), eta)
        t.sum().backward()
        assert torch.isfinite(d.grad).all()

    def test_tensor_eta_per_element(self):
        d, n = _random_pair(3, 6)
        eta = torch.tensor([0.6, 0.7, 0.8, 0.9, 1.0, 0.5], dtype=torch.float64)
        t, _ = refract(d, n, eta)
        for i in range(6):
            ti, _ = refract(d[i], n[i], float(eta[i]))
            torch.testing.assert_close(t[i], ti)

    def test_gradcheck(self):
        d, n = _random_pair(4, 8)
        eta = torch.full((8,), 1 / 1.5, dtype=torch.float64)  # air -> glass: never TIR
        inputs = (d.requires_grad_(), n.requires_grad_(), eta.requires_grad_())
        assert torch.autograd.gradcheck(lambda a, b, e: refract(a, b, e)[0], inputs)

    @SETTINGS
    @given(d=vec3, n=vec3, eta=st.floats(0.4, 2.5))
    def test_tangential_component_scaled_and_snell_law(self, d, n, eta):
        d = _unit(torch.tensor(d, dtype=torch.float64))
        n = _unit(torch.tensor(n, dtype=torch.float64))
        t, tir = refract(d, n, eta)
        if bool(tir):
            torch.testing.assert_close(t, reflect(d, n))
            return
        n_in = face_against(n, d)
        tan_d = d - (d @ n_in) * n_in
        tan_t = t - (t @ n_in) * n_in
        torch.testing.assert_close(tan_t, eta * tan_d, atol=1e-9, rtol=1e-9)
        # n1 sin(i) = n2 sin(t) with eta = n1 / n2
        sin_i = torch.linalg.cross(d, n_in).norm()
        sin_t = torch.linalg.cross(t, n_in).norm()
        torch.testing.assert_close(eta * sin_i, sin_t, atol=1e-9, rtol=1e-9)
        assert float(t @ n_in) <= 1e-12  # continues through the surface

    def test_bad_input(self):
        with pytest.raises(ShapeError, match="n:"):
            refract(torch.zeros(3), torch.zeros(2), 1.5)
        with pytest.raises(ShapeError, match="eta"):
            refract(torch.zeros(3), torch.zeros(3), -1.0)


class TestFresnelTransmittance:
    @pytest.mark.parametrize("n1,n2", [(1.0, 1.5), (1.5, 1.0), (1.0, 1.33), (1.7, 1.2)])
    def test_normal_incidence(self, n1, n2):
        T = fresnel_transmittance(torch.tensor([1.0], dtype=torch.float64), n1 / n2)
        expected = 1 - ((n1 - n2) / (n1 + n2)) ** 2
        torch.testing.assert_close(T, torch.tensor([expected], dtype=torch.float64))

    def test_zero_beyond_critical_angle_and_at_grazing(self):
        crit = math.asin(1 / 1.5)
        angles = torch.tensor([crit + 0.01, 1.0, 1.4, math.pi / 2], dtype=torch.float64)
        assert (fresnel_transmittance(torch.cos(angles), 1.5) == 0).all()
        # grazing from the optically thinner side reflects everything too
        torch.testing.assert_close(
            fresnel_transmittance(torch.tensor([0.0], dtype=torch.float64), 1 / 1.5),
            torch.zeros(1, dtype=torch.float64),
        )

    def test_eta_one_transmits_everything(self):
        c = torch.linspace(0.01, 1, 20, dtype=torch.float64)
        torch.testing.assert_close(fresnel_transmittance(c, 1.0), torch.ones_like(c))

    def test_known_value_45_degrees(self):
        # Hand computation for air -> glass (1.5) at 45 degrees.
        ci = math.cos(math.radians(45))
        st_ = math.sin(math.radians(45)) / 1.5
        ct = math.sqrt(1 - st_**2)
        rs = ((ci - 1.5 * ct) / (ci + 1.5 * ct)) ** 2
        rp = ((ct - 1.5 * ci) / (ct + 1.5 * ci)) ** 2
        T = fresnel_transmittance(torch.tensor(ci, dtype=torch.float64), 1 / 1.5)
        torch.testing.assert_close(T, torch.tensor(1 - 0.5 * (rs + rp), dtype=torch.float64))

    @SETTINGS
    @given(theta=st.floats(0.0, 1.5), ior=st.floats(1.05, 2.4))
    def test_reciprocity(self, theta, ior):
        """T(n1 -> n2, theta_i) = T(n2 -> n1, theta_t) (Stokes relations)."""
        sin_t = math.sin(theta) / ior
        T_in = fresnel_transmittance(torch.tensor(math.cos(theta), dtype=torch.float64), 1 / ior)
        T_out = fresnel_transmittance(
            torch.tensor(math.sqrt(1 - sin_t**2), dtype=torch.float64), ior
        )
        torch.testing.assert_close(T_in, T_out, atol=1e-9, rtol=1e-9)

    def test_decreases_with_angle(self):
        c = torch.cos(torch.linspace(0, 1.55, 50, dtype=torch.float64))
        T = fresnel_transmittance(c, 1 / 1.5)
        assert (T[1:] <= T[:-1] + 1e-12).all()

    def test_dtype_device(self, device, dtype):
        c = torch.linspace(0, 1, 7, device=device, dtype=dtype)
        T = fresnel_transmittance(c, 1.5)
        assert T.dtype == dtype and T.device.type == device.type
        assert ((T >= 0) & (T <= 1)).all()

    @pytest.mark.parametrize("eta", [1 / 1.5, 1.5])
    def test_gradcheck(self, eta):
        c = torch.linspace(0.8, 0.95, 5, dtype=torch.float64).requires_grad_()  # below critical
        e = torch.tensor(eta, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(fresnel_transmittance, (c, e))

    def test_gradient_finite_at_critical_angle(self):
        c = torch.tensor([math.sqrt(1 - 1 / 1.5**2)], dtype=torch.float64, requires_grad=True)
        fresnel_transmittance(c, 1.5).sum().backward()
        assert torch.isfinite(c.grad).all()

    def test_bad_input(self):
        with pytest.raises(ShapeError, match="eta"):
            fresnel_transmittance(torch.ones(3), 0.0)
        with pytest.raises(ShapeError, match="cos_i"):
            fresnel_transmittance([1.0], 1.5)


class TestSnellNormal:
    @SETTINGS
    @given(d=vec3, n=vec3, eta=st.floats(0.4, 2.5).filter(lambda e: abs(e - 1) > 0.02))
    def test_inverts_refract(self, d, n, eta):
        d = _unit(torch.tensor(d, dtype=torch.float64))
        n = _unit(torch.tensor(n, dtype=torch.float64))
        t, tir = refract(d, n, eta)
        cos_i = abs(float(d @ n))
        if bool(tir) or cos_i > 0.9999 or cos_i < 0.05:
            return  # undefined at normal incidence (d_in == d_out); ill-posed when grazing
        m = snell_normal(d, t, eta)
        torch.testing.assert_close(m, face_against(n, d), atol=1e-7, rtol=1e-7)
        assert float(m @ d) < 0

    def test_known_answer(self):
        d = _dir_at(math.radians(45))
        t = torch.tensor(
            [math.sin(math.radians(45)) / 1.5, 0.0, -math.sqrt(1 - 0.5 / 2.25)],
            dtype=torch.float64,
        )
        torch.testing.assert_close(
            snell_normal(d, t, 1 / 1.5), torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
        )

    def test_gradcheck(self):
        d, n = _random_pair(5, 12)
        n = face_against(n, d)
        cos_i = -(d * n).sum(-1)
        keep = (cos_i > 0.2) & (cos_i < 0.95)  # away from normal and grazing incidence
        d, n = d[keep], n[keep]
        assert d.shape[0] >= 4
        t, _ = refract(d, n, 1 / 1.4)
        eta = torch.tensor(1 / 1.4, dtype=torch.float64)
        inputs = (d.requires_grad_(), t.requires_grad_(), eta.requires_grad_())
        assert torch.autograd.gradcheck(snell_normal, inputs)

    def test_degenerate_is_finite(self):
        d = torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)
        assert torch.isfinite(snell_normal(d, d, 1.0)).all()

    def test_dtype_device(self, device, dtype):
        d, n = _random_pair(6, 10)
        t, _ = refract(d, n, 1 / 1.5)
        m = snell_normal(d.to(device, dtype), t.to(device, dtype), 1 / 1.5)
        assert m.dtype == dtype and m.device.type == device.type

    def test_bad_input(self):
        with pytest.raises(ShapeError, match="d_out"):
            snell_normal(torch.zeros(5, 3), torch.zeros(5, 4), 1.5)
