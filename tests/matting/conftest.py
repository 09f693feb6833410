"""A tiny virtual-lab scene for the matting tests (48x36 camera, 64x64 monitor)."""

from __future__ import annotations

import pytest

TINY_SCENE = """
name: tiny_sphere
rig:
  camera: {width: 48, height: 36, fov_x: 0.30}
  cameras:
    - {name: cam0, eye: [0.0, -0.6, 0.1], target: [0.0, 0.0, 0.1], up: [0.0, 0.0, 1.0]}
  monitor:
    n_rows: 64
    n_cols: 64
    width_m: 0.4
    height_m: 0.4
    center: [0.0, 0.2, 0.1]
    normal: [0.0, 1.0, 0.0]
    up: [0.0, 0.0, 1.0]
    gamma: 2.2
    brightness: 0.9
  monitor_positions: [0.0]
objects:
  - name: ball
    shape: {type: sphere, center: [0.0, 0.0, 0.1], radius: 0.05}
    ior: 1.5
    absorption: 0.0
ambient: [0.0, 0.0, 0.0]
noise_sigma: 0.005
supersample: 2
tir: drop
max_bounces: 8
"""


@pytest.fixture(scope="session")
def tiny_scene_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("scene") / "tiny_sphere.yaml"
    path.write_text(TINY_SCENE)
    return path


@pytest.fixture(scope="session")
def tiny_trace(tiny_scene_path):
    from torchrecon.sim import load_scene

    return load_scene(tiny_scene_path).trace()
