"""The robot-scene additions of the ToF simulator: wall, textures, multipath, flying pixels and
the seeded scene families."""

from __future__ import annotations

import math

import pytest
import torch

from tests.tof.conftest import down_camera
from torchrecon.errors import FormatError
from torchrecon.geometry.transforms import look_at
from torchrecon.sim.tof import (
    FAMILIES,
    FLOOR_ID,
    TABLE_ID,
    WALL_ID,
    Table,
    ToFScene,
    ToFSensorModel,
    _flying_pixels,
    _multipath,
    family_scene,
    robot_views,
)


def _small(**kw) -> ToFSensorModel:
    return ToFSensorModel(width=32, height=24, cx=15.5, cy=11.5, **kw)


def test_wall_range_and_id_closed_form():
    """A camera at x = 0 looking along +x at a wall x = 1.3 (no table top in between): the centre
    pixel sees the wall at range 1.3 with amplitude scale * albedo / 1.3^2."""
    sensor = _small(specular_ks=0.0)
    table = Table(albedo=0.6, x_range=(5.0, 6.0), wall_x=1.3, wall_albedo=0.4, floor_z=-2.0)
    eye = torch.tensor([0.0, 0.0, 0.2], dtype=torch.float64)
    T = look_at(eye, eye + torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64))
    f, g = ToFScene(table=table, sensor=sensor).render(T, noise=False, supersample=1)
    i, j = 12, 16  # the pixel whose ray passes closest to the optical axis
    ray = torch.tensor([(j - 15.5) / 250.0, (i - 11.5) / 250.0, 1.0], dtype=torch.float64)
    s = 1.3 * float(ray.norm())
    assert int(g.object_id[i, j]) == WALL_ID
    assert abs(float(f.points[i, j].norm()) - s) < 1e-6
    expect = sensor.amplitude_scale * 0.4 * (1.0 / float(ray.norm())) / s**2
    assert abs(float(f.amplitude[i, j]) - expect) < 1e-6


@pytest.mark.parametrize("kind", ["wood", "checker", "speckle"])
def test_texture_modulates_the_albedo_within_its_amplitude(kind):
    T = down_camera(0.6)
    sensor = _small(specular_ks=0.0)
    flat = ToFScene(table=Table(albedo=0.5), sensor=sensor).render(T, noise=False, supersample=1)
    tex = ToFScene(table=Table(albedo=0.5, texture=0.3, texture_kind=kind), sensor=sensor).render(
        T, noise=False, supersample=1
    )
    r = tex[0].amplitude / flat[0].amplitude
    assert float((r - 1).abs().max()) <= 0.3 + 1e-6
    assert float((r - 1).abs().max()) > 0.05  # it does modulate
    assert torch.allclose(tex[0].depth, flat[0].depth)


def test_multipath_on_a_uniform_image_is_closed_form():
    """Uniform amplitude a and range r: the blur is the identity, so the amplitude becomes
    (1 + m) a and the range (r + m (r + delay)) / (1 + m)."""
    sen = ToFSensorModel(multipath=0.1, multipath_delay=0.08, multipath_sigma=3.0)
    for dtype in (torch.float32, torch.float64):
        amp = torch.full((20, 30), 0.2, dtype=dtype)
        rng = torch.full((20, 30), 0.9, dtype=dtype)
        a, r = _multipath(amp, rng, sen)
        assert a.dtype == dtype
        assert torch.allclose(a, torch.full_like(a, 0.22), atol=1e-6)
        expect = (0.9 + 0.1 * (0.9 + 0.08)) / 1.1
        assert torch.allclose(r, torch.full_like(r, expect), atol=1e-6)


def test_multipath_lightens_a_dark_spot_and_lengthens_its_range():
    sen = ToFSensorModel(multipath=0.1, multipath_sigma=4.0)
    amp = torch.full((40, 40), 0.3, dtype=torch.float64)
    amp[18:22, 18:22] = 0.1
    rng = torch.full_like(amp, 1.0)
    a, r = _multipath(amp, rng, sen)
    ratio_before = 0.1 / 0.3
    ratio_after = float(a[20, 20] / a[2, 2])
    assert ratio_before < ratio_after < 1.0
    assert float(r[20, 20]) > float(r[2, 2]) > 1.0


def test_flying_pixels_only_at_depth_edges_and_between_the_surfaces():
    sen = ToFSensorModel(flying_pixels=1.0, flying_edge=0.05)
    rng = torch.full((10, 12), 1.0, dtype=torch.float64)
    rng[:, 6:] = 1.5
    out = _flying_pixels(rng, sen, torch.Generator().manual_seed(0))
    changed = out != rng
    assert changed[:, 5:7].all()  # both columns next to the step
    assert not changed[:, :5].any() and not changed[:, 7:].any()
    assert bool(((out >= 1.0) & (out <= 1.5)).all())
    again = _flying_pixels(rng, sen, torch.Generator().manual_seed(0))
    assert torch.equal(out, again)


def test_families_are_seeded_and_objects_stand_on_the_table():
    for name in FAMILIES:
        a, va = family_scene(name, 7)
        b, vb = family_scene(name, 7)
        assert va == vb and a.table == b.table
        assert [(o.name, o.center) for o in a.objects] == [(o.name, o.center) for o in b.objects]
        assert a.objects, name
        for o in a.objects:
            r = getattr(o, "radius", None) or 0.5 * math.hypot(*o.size[:2])
            assert o.center[0] + r <= a.table.x_range[1]


def test_edge_family_shows_the_table_edge_and_what_lies_beyond():
    scene, views = family_scene("edge", 3)
    assert scene.table.x_range[1] < 1.25
    T1, _ = robot_views(**views)
    sensor = scene.sensor
    small = ToFScene(
        table=scene.table,
        objects=[],
        sensor=ToFSensorModel(width=44, height=36, fx=62.5, fy=62.5, cx=21.5, cy=17.5),
    )
    _, g = small.render(T1, noise=False, supersample=1)
    ids = set(g.object_id.unique().tolist())
    assert TABLE_ID in ids and (FLOOR_ID in ids or WALL_ID in ids)
    assert sensor.multipath > 0 and sensor.flying_pixels > 0


def test_clutter_family_puts_opaque_objects_against_glasses():
    touching = 0
    for seed in range(6):
        scene, _ = family_scene("clutter", seed)
        glasses = [o for o in scene.objects if o.transparent]
        others = [o for o in scene.objects if not o.transparent and o.name != "patch"]
        for o in others:
            r = getattr(o, "radius", None) or 0.5 * math.hypot(*o.size[:2])
            for g in glasses:
                gap = math.hypot(o.center[0] - g.center[0], o.center[1] - g.center[1])
                touching += gap - r - g.radius <= 0.013
    assert touching >= 3


def test_unknown_family_is_one_line():
    with pytest.raises(FormatError, match="expected one of"):
        family_scene("kitchen", 0)
