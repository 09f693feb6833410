"""simulate_turntable: the virtual lab's turntable scenes as the full model's inputs."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from torchrecon.errors import TorchreconError
from torchrecon.fullmodel import (
    TURNTABLE_SHAPES,
    SimulatedTurntable,
    simulate_turntable,
    turntable_scene_path,
)
from torchrecon.sim.scenes import load_scene

ROOT = Path(__file__).resolve().parents[2]
SIZE = 40
N_VIEWS = 6
F64 = torch.float64


def _small_scene(name: str):
    return load_scene(
        turntable_scene_path(name), {"rig": {"camera": {"width": SIZE, "height": SIZE}}}
    )


@pytest.fixture(scope="module")
def ring():
    scene = _small_scene("ring")
    return scene, simulate_turntable(scene, n_views=N_VIEWS)


def _line_distance(p, a, d):
    r = p - a
    return (r - (r * d).sum(-1, keepdim=True) * d).norm(dim=-1)


def test_api_and_fields(ring):
    _, st = ring
    assert TURNTABLE_SHAPES == ("bowl", "saddle", "ring", "figurine", "convex", "dish")
    for name in TURNTABLE_SHAPES:
        assert turntable_scene_path(name) == ROOT / "configs" / "scenes" / f"turntable_{name}.yaml"
    assert isinstance(st, SimulatedTurntable)
    v = st.views
    assert v.n_views == N_VIEWS and v.image_size == (SIZE, SIZE)
    assert v.silhouettes.dtype == torch.bool and v.K.dtype == F64
    assert len(v.correspondences) == N_VIEWS
    assert st.ior == 1.5 and st.name == "turntable_ring"
    assert st.angles == pytest.approx([2 * math.pi * k / N_VIEWS for k in range(N_VIEWS)])
    assert st.n_interfaces.shape == (N_VIEWS, SIZE, SIZE)
    m = trimesh.Trimesh(st.mesh.vertices, st.mesh.faces, process=True)
    assert m.is_watertight and m.volume > 0 and m.euler_number == 0


def test_exact_correspondences_meet_the_traced_exit_points(ring):
    """Every valid pixel's incident ray passes the back-surface exit point that the scene's own
    per-view trace finds, and its exit ray passes the front point (1e-6 m)."""
    scene, st = ring
    axis = scene.rig.turntable.axis
    n_multi = 0
    for v, a in enumerate(st.angles):
        tr = scene.trace(turntable_angle=a, dtype=F64)
        c = st.views.correspondences[v]
        assert torch.equal(st.views.silhouettes[v], tr.hit)
        To = axis.T_obj_world(a)
        back = tr.back_point @ To[:3, :3].T + To[:3, 3]
        front = tr.front_point @ To[:3, :3].T + To[:3, 3]
        ok = c.valid
        assert bool((ok <= tr.hit).all())
        assert int(ok.sum()) > 0.5 * int(tr.hit.sum())
        assert float(_line_distance(back, c.in_point, c.in_dir)[ok].max()) < 1e-6
        assert float(_line_distance(front, c.exit_origin, c.exit_dir)[tr.hit].max()) < 1e-6
        # the light travels from the monitor toward the object
        to_back = back - c.in_point
        assert bool(((to_back * c.in_dir).sum(-1)[ok] > 0).all())
        n_multi += int((ok & (st.n_interfaces[v] == 4)).sum())
    assert n_multi > 0  # the ring: rays that cross it twice (four interfaces) are kept


@pytest.mark.parametrize("name", ["bowl", "saddle", "figurine", "convex", "dish"])
def test_exact_correspondences_of_the_other_shapes(name):
    scene = load_scene(turntable_scene_path(name), {"rig": {"camera": {"width": 28, "height": 28}}})
    st = simulate_turntable(scene, n_views=2)
    for v, a in enumerate(st.angles):
        tr = scene.trace(turntable_angle=a, dtype=F64)
        c = st.views.correspondences[v]
        assert torch.equal(st.views.silhouettes[v], tr.hit)
        To = scene.rig.turntable.axis.T_obj_world(a)
        back = tr.back_point @ To[:3, :3].T + To[:3, 3]
        assert int(c.valid.sum()) > 0.4 * int(tr.hit.sum())
        assert float(_line_distance(back, c.in_point, c.in_dir)[c.valid].max()) < 1e-6


def test_ground_truth_lies_inside_the_visual_hull(ring):
    _, st = ring
    v = st.views
    pts = torch.as_tensor(np.asarray(st.mesh.vertices), dtype=F64)

    def inside_all(p):
        uv, z = v.cameras.project(p[None].expand(v.n_views, -1, -1))
        px = torch.round(uv).long()
        H, W = v.image_size
        inb = (px[..., 0] >= 0) & (px[..., 0] < W) & (px[..., 1] >= 0) & (px[..., 1] < H) & (z > 0)
        # pixel centres: a point on the rim may project just outside a pixel whose centre
        # ray hits, so the silhouettes are grown by one pixel
        sil = torch.nn.functional.max_pool2d(v.silhouettes[:, None].float(), 3, 1, 1)[:, 0] > 0
        idx = px[..., 1].clamp(0, H - 1) * W + px[..., 0].clamp(0, W - 1)
        look = torch.gather(sil.reshape(v.n_views, -1), 1, idx)
        return (look & inb).all(0)

    assert bool(inside_all(pts).all())
    # the check can fail: the object moved by 1 cm is not inside every view's silhouette
    assert not bool(inside_all(pts + torch.tensor([0.01, 0.0, 0.0], dtype=F64)).all())


def test_noise_is_seeded_and_of_the_stated_size(ring):
    scene, exact = ring
    a = simulate_turntable(scene, n_views=2, noise_px=0.5, seed=1)
    b = simulate_turntable(scene, n_views=2, noise_px=0.5, seed=1)
    c = simulate_turntable(scene, n_views=2, noise_px=0.5, seed=2)
    e = simulate_turntable(scene, n_views=2)
    ca, cb, cc, ce = (s.views.correspondences[1] for s in (a, b, c, e))
    assert torch.equal(ca.in_point, cb.in_point) and torch.equal(ca.in_dir, cb.in_dir)
    assert not torch.equal(ca.in_point, cc.in_point)
    # the incident ray's point is the near screen point: its error is the noise itself, a 2D
    # Gaussian of 0.5 monitor pixels per coordinate (Rayleigh median 1.1774 sigma)
    both = ca.valid & ce.valid
    err = (ca.in_point - ce.in_point).norm(dim=-1)[both]
    pitch = scene.rig.monitor.width_m / scene.rig.monitor.n_cols
    expected = 1.1774 * 0.5 * pitch
    assert int(both.sum()) > 200
    assert abs(float(err.median()) / expected - 1) < 0.15
    # views at the same angle (0 and pi) do not depend on how many views are taken
    assert torch.equal(exact.views.silhouettes[[0, 3]], e.views.silhouettes)
    assert torch.equal(exact.views.correspondences[3].in_dir, ce.in_dir)


def test_size_keeps_the_field_of_view():
    st = simulate_turntable(turntable_scene_path("convex"), n_views=2, size=24)
    full = load_scene(turntable_scene_path("convex")).rig.cameras.K[0]
    K = st.views.K[0]
    assert st.views.image_size == (24, 24)
    assert float(K[0, 0]) == pytest.approx(float(full[0, 0]) * 24 / 256, rel=1e-12)
    assert float(K[0, 2]) == pytest.approx(11.5, abs=1e-9)
    assert float(st.views.silhouettes.float().mean()) > 0.1


def test_bad_input():
    with pytest.raises(TorchreconError, match="expected one of bowl, saddle"):
        turntable_scene_path("teapot")
    with pytest.raises(TorchreconError, match="expected a scene with a turntable"):
        simulate_turntable(ROOT / "configs" / "scenes" / "sphere_2pos.yaml")
    with pytest.raises(TorchreconError, match="two monitor positions"):
        simulate_turntable(ROOT / "configs" / "scenes" / "torus_knot.yaml")
    with pytest.raises(TorchreconError, match="noise_px: expected >= 0, found -1"):
        simulate_turntable(turntable_scene_path("ring"), noise_px=-1.0)


def test_simulate_cli_writes_a_turntable_capture_with_its_mesh(tmp_path, capsys):
    from torchrecon.capture.format import CaptureManifest
    from torchrecon.capture.ground_truth import load_ground_truth, load_ground_truth_mesh
    from torchrecon.cli import main

    out = tmp_path / "cap"
    sets = ["rig.camera.width=12", "rig.camera.height=12", "rig.monitor.n_rows=24",
            "rig.monitor.n_cols=24"]  # fmt: skip
    argv = ["simulate", str(turntable_scene_path("convex")), "--patterns", "white",
            "--out", str(out), "--views", "0:360:45deg", "--quiet"]  # fmt: skip
    for s in sets:
        argv += ["--set", s]
    assert main(argv) == 0
    assert "ground-truth mesh (object frame, metres)" in capsys.readouterr().out
    man = CaptureManifest.load(out)
    angles = sorted({round(math.degrees(f.turntable_angle), 6) for f in man.frames})
    assert angles == [45.0 * k for k in range(8)]
    assert len(man.frames) == 8 * 2  # 8 views x 2 monitor positions x 1 pattern
    mesh = load_ground_truth_mesh(out)
    truth = simulate_turntable(turntable_scene_path("convex"), n_views=1, size=4).mesh
    assert mesh.is_watertight and mesh.volume > 0
    assert np.allclose(np.asarray(mesh.vertices), np.asarray(truth.vertices), atol=1e-6)
    assert len(mesh.faces) == len(truth.faces)
    # the mesh is in the object frame: at each view, the camera moved into the object frame
    # and traced against the saved mesh finds the surface points the capture's trace found
    from torchrecon.geometry.cameras import PinholeCamera
    from torchrecon.sim.shapes import TriangleMesh

    tm = TriangleMesh(np.asarray(mesh.vertices), np.asarray(mesh.faces))
    _, views = load_ground_truth(out)
    axis = load_scene(turntable_scene_path("convex")).rig.turntable.axis
    for gv in views[::5]:
        a = gv.arrays
        To = axis.T_obj_world(gv.turntable_angle)
        cam = PinholeCamera(a["camera_K"].to(F64), To @ a["camera_T_world_cam"].to(F64), 12, 12)
        o, d = cam.pixel_rays()
        t, _, hit = tm.intersect(o.reshape(-1, 3), d.reshape(-1, 3))
        assert torch.equal(hit.reshape(12, 12), a["hit"].bool())
        p = (o.reshape(-1, 3) + t[:, None] * d.reshape(-1, 3))[hit]
        fp = a["front_point"].to(F64).reshape(-1, 3)[hit]
        fp = fp @ To[:3, :3].T + To[:3, 3]
        assert float((p - fp).norm(dim=-1).max()) < 1e-5  # the capture is traced in float32


def test_ground_truth_mesh_only_for_turntable_scenes(tmp_path):
    from torchrecon.capture.ground_truth import load_ground_truth_mesh
    from torchrecon.capture.simulate import turntable_mesh

    assert turntable_mesh(load_scene(ROOT / "configs" / "scenes" / "sphere_2pos.yaml")) is None
    glass = load_scene(ROOT / "configs" / "scenes" / "glass.yaml")
    assert glass.rig.turntable is not None and turntable_mesh(glass) is None  # no mesh of it
    blob = turntable_mesh(load_scene(ROOT / "configs" / "scenes" / "blob.yaml"))
    assert blob is not None and blob.volume > 0
    (tmp_path / "ground_truth").mkdir()
    (tmp_path / "ground_truth" / "ground_truth.json").write_text(
        '{"format": "torchrecon.ground_truth", "version": 1, "scene": "s", "views": []}'
    )
    assert load_ground_truth_mesh(tmp_path) is None


def test_the_solid_dish_and_its_hollow():
    """The solid dish (sim.shapes.dish): watertight, genus 0, its volume the cylinder's less the
    hollow's spherical cap (closed forms, to the rounding and the wobble), the hollow open."""
    from torchrecon.sim.shapes import dish

    R, H, a, dd = 0.045, 0.04, 0.033, 0.016
    m = dish(R, H, a, dd, wobble=0.0).to_trimesh()
    merged = trimesh.Trimesh(m.vertices, m.faces, process=True)
    assert merged.is_watertight and merged.volume > 0 and merged.euler_number == 2
    rs = (a * a + dd * dd) / (2 * dd)
    cap = math.pi * dd * dd * (3 * rs - dd) / 3
    # the rounded edges (4 mm) take about 2 % off the cylinder
    assert m.volume == pytest.approx(math.pi * R * R * H - cap, rel=0.04)
    probe = np.array([[0.0, 0.0, H / 2 - dd + 0.003], [0.0, 0.0, H / 2 - dd - 0.003]])
    assert merged.contains(probe).tolist() == [False, True]  # in the hollow / in the glass


def test_the_dish_refracts_twice_the_thin_bowl_four_times():
    """The counted interfaces along the rays of the valid correspondences (the tracer's
    n_interfaces): nearly every ray through the solid dish crosses two (the two-refraction
    method's assumption; a few graze its rim into the hollow); most rays through the thin-walled
    bowl cross four (outer wall, inner wall, inner wall, outer wall)."""
    share = {}
    for name in ("dish", "bowl"):
        st = simulate_turntable(_small_scene(name), n_views=2)
        valid = torch.stack([c.valid for c in st.views.correspondences])
        n = st.n_interfaces[valid]
        assert int(valid.sum()) > 0
        share[name] = (float((n == 2).float().mean()), float((n == 4).float().mean()))
    # measured (8 views of 64 x 64): dish 99.5 % two, bowl 82 % four
    assert share["dish"][0] > 0.97 and share["bowl"][1] > 0.5, share
