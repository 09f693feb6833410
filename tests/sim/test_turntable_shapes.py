"""The procedural solids with concavities and the turntable scenes built on them."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from torchrecon.config import load_yaml_mapping
from torchrecon.errors import FormatError, ShapeError
from torchrecon.sim import shapes as S
from torchrecon.sim.scenes import load_scene, scene_from_dict

ROOT = Path(__file__).resolve().parents[2]
MAKERS = {
    "bowl": S.bowl,
    "saddle": S.saddle,
    "ring": S.ring,
    "figurine": S.figurine,
    "convex": S.superquadric,
}
CONCAVE = ("bowl", "saddle", "ring", "figurine")


@pytest.fixture(scope="module")
def meshes() -> dict[str, trimesh.Trimesh]:
    return {name: fn().to_trimesh() for name, fn in MAKERS.items()}


@pytest.mark.parametrize("name", list(MAKERS))
def test_watertight_outward_and_sized(meshes, name):
    m = meshes[name]
    merged = trimesh.Trimesh(m.vertices, m.faces, process=True)
    assert merged.is_watertight and merged.is_winding_consistent
    assert m.volume > 0  # outward faces
    # the working volume of the scenes: about 5 cm radius around the origin
    assert np.abs(m.vertices).max() < 0.06
    assert (m.bounds[1] - m.bounds[0]).max() > 0.08


@pytest.mark.parametrize("name", list(MAKERS))
def test_genus(meshes, name):
    m = trimesh.Trimesh(meshes[name].vertices, meshes[name].faces, process=True)
    genus = (2 - m.euler_number) // 2
    assert genus == (1 if name == "ring" else 0)
    assert len(m.split(only_watertight=False)) == 1


@pytest.mark.parametrize("name", list(MAKERS))
def test_concavity_against_convex_hull(meshes, name):
    m = meshes[name]
    ratio = m.volume / m.convex_hull.volume
    if name in CONCAVE:
        assert ratio < 0.8, ratio  # measured 0.37 (bowl) to 0.73 (ring)
    else:
        assert ratio > 0.999, ratio


@pytest.mark.parametrize("name", list(MAKERS))
def test_rays_enter_against_the_outward_normal(name):
    mesh = MAKERS[name]()
    g = torch.Generator().manual_seed(3)
    o = torch.nn.functional.normalize(torch.randn(400, 3, generator=g, dtype=torch.float64), dim=-1)
    o = 0.3 * o
    aim = 0.02 * (2 * torch.rand(400, 3, generator=g, dtype=torch.float64) - 1)
    d = torch.nn.functional.normalize(aim - o, dim=-1)
    t, n, hit = mesh.intersect(o, d)
    assert int(hit.sum()) > 100
    assert bool(((d * n).sum(-1)[hit] < 0).all())


def test_seed_and_wobble():
    a, b = S.figurine(seed=0, pitch=3e-3), S.figurine(seed=0, pitch=3e-3)
    assert torch.equal(a.vertices, b.vertices)
    c = S.figurine(seed=1, pitch=3e-3)
    assert c.vertices.shape != a.vertices.shape or not torch.equal(a.vertices, c.vertices)
    r0, r1 = S.ring(seed=0, pitch=3e-3).to_trimesh(), S.ring(seed=5, pitch=3e-3).to_trimesh()
    assert abs(r0.volume - r1.volume) > 1e-9
    flat = S.ring(wobble=0.0).to_trimesh()  # an exact torus: volume 2 pi^2 R r^2
    exact = 2 * math.pi**2 * 0.034 * 0.014**2
    assert abs(flat.volume - exact) / exact < 0.01


def test_bad_parameters():
    with pytest.raises(ShapeError, match="wall"):
        S.bowl(radius=0.04, wall=0.05)
    with pytest.raises(ShapeError, match="tube"):
        S.ring(radius=0.01, tube=0.02)
    with pytest.raises(ShapeError, match="reaching the box"):
        S.mesh_from_sdf(lambda p: np.linalg.norm(p, axis=-1) - 0.05, (-0.02,) * 3, (0.02,) * 3)
    with pytest.raises(ShapeError, match="grid voxels"):
        S.superquadric(pitch=1e-5)


def test_shape_mesh_of_analytic_shapes():
    m = S.shape_mesh(S.Sphere((0.0, 0.0, 0.1), 0.05))
    assert abs(m.volume - 4 / 3 * math.pi * 0.05**3) / (4 / 3 * math.pi * 0.05**3) < 2e-3
    assert np.allclose(m.vertices.mean(0), (0.0, 0.0, 0.1), atol=1e-6)
    assert S.shape_mesh(S.Plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))) is None


# ---------------------------------------------------------------------- the scenes
def _scene_dict(shape: dict) -> dict:
    return {
        "rig": {
            "camera": {"width": 8, "height": 8, "fov_x": 0.3, "eye": [0.0, -0.6, 0.0],
                       "target": [0.0, 0.0, 0.0]},
            "monitor": {
                "n_rows": 8, "n_cols": 8, "width_m": 0.4, "height_m": 0.4,
                "center": [0.0, 0.2, 0.0], "normal": [0.0, 1.0, 0.0],
            },
        },
        "objects": [{"shape": shape}],
    }  # fmt: skip


def test_scene_parser_reads_the_solids():
    sc = scene_from_dict(
        _scene_dict({"type": "ring", "radius": 0.03, "tube": 0.01, "pitch": 0.002})
    )
    m = sc.objects[0].shape.to_trimesh()
    assert m.volume > 0 and np.abs(m.vertices).max() < 0.05
    with pytest.raises(FormatError, match=r"objects\[0\]\.shape\.radiu"):
        scene_from_dict(_scene_dict({"type": "bowl", "radiu": 0.04}))
    with pytest.raises(FormatError, match=r"objects\[0\]\.shape.*wall"):
        scene_from_dict(_scene_dict({"type": "bowl", "radius": 0.04, "wall": 0.05}))
    with pytest.raises(FormatError, match="figurine"):
        scene_from_dict(_scene_dict({"type": "statue"}))


@pytest.mark.parametrize("name", list(MAKERS))
def test_turntable_scenes(name):
    sc = load_scene(
        ROOT / "configs" / "scenes" / f"turntable_{name}.yaml",
        {"rig": {"camera": {"width": 24, "height": 24}}},
    )
    cam = load_yaml_mapping(ROOT / "configs" / "scenes" / f"turntable_{name}.yaml")["rig"]["camera"]
    assert (cam["width"], cam["height"]) == (256, 256)
    tt = sc.rig.turntable
    assert len(tt.angles) == 72 and len(sc.rig.monitor_positions) == 2
    assert torch.allclose(sc.objects[0].ior, torch.full((3,), 1.5, dtype=torch.float64))
    assert torch.allclose(tt.axis_dir, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    m = sc.objects[0].shape.to_trimesh()
    centre = m.bounds.mean(0)
    assert np.hypot(*(centre[:2] - tt.axis_point[:2].numpy())) < 0.005  # axis through it
    # the monitor is seen behind the whole object: every pixel that misses the object sees
    # the monitor's active area at both positions, from every side
    for a in (0.0, math.pi / 3, 2.2, math.pi):
        hit = None
        for p in (0, 1):
            r = sc.trace(monitor_position=p, turntable_angle=a, dtype=torch.float64)
            hit = r.hit
            assert bool(r.on_monitor[..., 0, 0][~hit].all())
        assert 0 < int(hit.sum()) < hit.numel()  # the object is in view and not cropped...
        assert not bool(hit[0].any() | hit[-1].any() | hit[:, 0].any() | hit[:, -1].any())
