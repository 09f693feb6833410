"""Physics of the ToF simulator against closed forms."""

from __future__ import annotations

import math

import pytest
import torch

from tests.tof.conftest import down_camera
from torchrecon.geometry.transforms import transform_points
from torchrecon.sim.tof import (
    GlassPart,
    Table,
    ToFScene,
    ToFSensorModel,
    TransparentObject,
    dark_patch,
)


def _puck(thickness, absorption, ior=1.5):
    """A wide solid glass disc lying on the table (a slab under a downward camera)."""
    return TransparentObject(
        "puck", (0.75, 0.0), [GlassPart(0.3, 0.0, 0.0, thickness)], ior, absorption
    )


def _small(**kw) -> ToFSensorModel:
    """A 32 x 24 crop of the sensor (same focal length) to keep the tests fast."""
    return ToFSensorModel(width=32, height=24, cx=15.5, cy=11.5, **kw)


def _centre_pixel(frame):
    return frame.height // 2, frame.width // 2


class TestGlassShadow:
    def test_measured_points_lie_on_the_table_behind_the_glass(self, glass_pair):
        f1, g1, T1 = glass_pair["f1"], glass_pair["g1"], glass_pair["T1"]
        glass = g1.object_id == 0
        ok = glass & f1.valid
        assert int(ok.sum()) > 300
        p_world = transform_points(T1.to(torch.float64), g1.clean_points[ok].to(torch.float64))
        z = p_world[:, 2]
        # the noise-free measured points are on the table top (z = 0), not on the glass
        assert float(z.abs().quantile(0.95)) < 0.006
        # ...and behind the glass surface the pixel actually sees
        d_meas = g1.clean_points[ok].norm(dim=-1)
        d_glass = g1.true_points[ok].norm(dim=-1)
        assert float((d_meas > d_glass + 0.01).float().mean()) > 0.95

    def test_glass_is_darker_than_the_table(self, glass_pair):
        f1, g1 = glass_pair["f1"], glass_pair["g1"]
        glass = (g1.object_id == 0) & (g1.glass_fraction == 1)
        table = g1.object_id == -2
        assert float(f1.amplitude[glass].median()) < 0.8 * float(f1.amplitude[table].median())


class TestAbsorption:
    def test_two_pass_attenuation_matches_closed_form(self):
        """Normal incidence through a slab: amplitude ratio = (T_F^2 exp(-a L))^2."""
        sensor = _small(specular_ks=0.0)
        T = down_camera(0.6)
        tau, alpha, n = 0.01, 40.0, 1.5
        plain = ToFScene(table=Table(albedo=0.6), objects=[], sensor=sensor)
        slab = ToFScene(table=Table(albedo=0.6), objects=[_puck(tau, alpha, n)], sensor=sensor)
        f0, _ = plain.render(T, noise=False, supersample=1)
        f1, g1 = slab.render(T, noise=False, supersample=1)
        i, j = _centre_pixel(f0)
        L = tau - 3e-4  # parts standing on the table are lifted by 0.3 mm (sim/tof.py)
        F = 1 - ((n - 1) / (n + 1)) ** 2
        one_pass = F * F * math.exp(-alpha * L)
        ratio = float(f1.amplitude[i, j] / f0.amplitude[i, j])
        assert abs(ratio - one_pass**2) < 1e-4 * one_pass**2 + 1e-6
        assert abs(float(g1.transmittance[i, j]) - one_pass) < 1e-5
        # the range is the optical path: the glass counts n times
        r0 = float(f0.points[i, j].norm())
        r1 = float(f1.points[i, j].norm())
        assert abs((r1 - r0) - (n - 1) * L) < 2e-5

    def test_specular_highlight_closed_form(self):
        """At normal incidence the first glass surface mirrors scale * ks * R_F / s^2 back."""
        ks = 2.0
        sensor = _small(specular_ks=ks)
        T = down_camera(0.6)
        tau = 0.01
        off = ToFScene(
            table=Table(albedo=0.6), objects=[_puck(tau, 40.0)], sensor=_small(specular_ks=0.0)
        )
        on = ToFScene(table=Table(albedo=0.6), objects=[_puck(tau, 40.0)], sensor=sensor)
        fa, _ = off.render(T, noise=False, supersample=1)
        fb, _ = on.render(T, noise=False, supersample=1)
        i, j = _centre_pixel(fa)
        # the pixel ray is slightly off the optical axis: its cosine enters the Phong lobe
        x, y = (j - sensor.cx) / sensor.fx, (i - sensor.cy) / sensor.fy
        cos = 1.0 / math.sqrt(1 + x * x + y * y)
        s1 = (0.6 - tau) / cos
        R = ((1.5 - 1) / (1.5 + 1)) ** 2  # Fresnel reflectance at (near) normal incidence
        expect = sensor.amplitude_scale * ks * R * cos**sensor.specular_shininess / s1**2
        assert abs(float(fb.amplitude[i, j] - fa.amplitude[i, j]) - expect) < 1e-3 * expect

    def test_patch_has_correct_depth(self):
        """A dark patch changes the amplitude (albedo ratio) but not the depth."""
        T = down_camera(0.6)
        sensor = _small(specular_ks=0.0)
        a = ToFScene(table=Table(albedo=0.6), objects=[], sensor=sensor).render(
            T, noise=False, supersample=1
        )[0]
        b = ToFScene(
            table=Table(albedo=0.6),
            objects=[dark_patch((0.75, 0.0), (0.1, 0.1), 0.0, 0.15)],
            sensor=sensor,
        )
        fb = b.render(T, noise=False, supersample=1)[0]
        i, j = _centre_pixel(a)
        assert abs(float(fb.amplitude[i, j] / a.amplitude[i, j]) - 0.25) < 1e-5
        assert abs(float(fb.depth[i, j] - a.depth[i, j])) < 1e-6


class TestNoise:
    def test_seeded_and_bounded(self):
        T = down_camera(0.6, dtype=torch.float32)
        sc = ToFScene(table=Table(albedo=0.6), objects=[], sensor=_small())
        a1 = sc.render(T, seed=5, supersample=1)[0]
        a2 = sc.render(T, seed=5, supersample=1)[0]
        clean = sc.render(T, noise=False, supersample=1)[0]
        assert torch.equal(a1.amplitude, a2.amplitude)
        dz = (a1.depth - clean.depth)[clean.valid]
        # range noise sigma = range_noise * sqrt(a_ref / a); measured within 30 %
        sigma = sc.sensor.range_noise * torch.sqrt(sc.sensor.a_ref / clean.amplitude[clean.valid])
        assert 0.7 < float(dz.std() / sigma.mean()) < 1.3


class TestSceneFile:
    """ToF scene YAML: every field is checked by the settings layer, errors name the field."""

    def test_example_scene_loads(self):
        from torchrecon.sim.tof import load_tof_scene

        scene, views = load_tof_scene("configs/tof/example_scene.yaml")
        assert scene.name == "example" and len(scene.objects) == 4
        assert scene.table.texture == 0.03 and views["distance"] == 0.62
        assert set(views) == {"target", "distance", "height", "lateral"}

    @pytest.mark.parametrize(
        ("doc", "msg"),
        [
            ({"objets": []}, r"S: unknown field 'objets'"),
            ({"table": {"albdo": 0.5}}, r"S: unknown field 'table\.albdo'"),
            ({"table": {"albedo": "dark"}}, r"S: field 'table\.albedo': expected a number"),
            ({"table": {"albedo": -1}}, r"S: field 'table\.albedo': expected >= 0, found -1"),
            ({"objects": [{"kind": "vase", "center": [0, 0]}]}, r"objects\[0\]\.kind: expected"),
            ({"objects": [{"kind": "cup"}]}, r"objects\[0\] \(cup\): field 'center': missing"),
            (
                {"objects": [{"kind": "cup", "center": [0, 0], "radus": 1}]},
                r"objects\[0\] \(cup\): unknown field 'radus'",
            ),
            (
                {"objects": [{"kind": "cup", "center": [0, 0], "radius": "big"}]},
                r"objects\[0\] \(cup\): field 'radius': expected a number, found 'big'",
            ),
            ({"views": {"distnce": 1.0}}, r"S: views: unknown field 'distnce'"),
            ({"views": {"distance": -1.0}}, r"S: views: field 'distance': expected > 0"),
        ],
    )
    def test_bad_fields(self, doc, msg):
        from torchrecon.errors import FormatError
        from torchrecon.sim.tof import scene_from_dict

        with pytest.raises(FormatError, match=msg):
            scene_from_dict(doc, "S")
