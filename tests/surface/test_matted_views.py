"""The surface stage's end-to-end inputs from simulated, matted photographs."""

from __future__ import annotations

import math
from pathlib import Path

import torch

from torchrecon.matting.plan import make_plan
from torchrecon.sim import load_scene
from torchrecon.surface.matted_views import matted_views

SCENE = Path(__file__).resolve().parents[2] / "configs" / "scenes" / "sphere_2pos.yaml"


def test_front_and_back_views_from_mattes():
    scene = load_scene(
        SCENE,
        {"rig": {"camera": {"width": 32, "height": 32, "fov_x": 0.25},
                 "turntable": {"axis_point": [0, 0, 0.1], "axis_dir": [0, 0, 1],
                               "angles": [0.0, math.pi]}}},
    )  # fmt: skip
    mon = scene.rig.monitor
    plan = make_plan(mon.n_rows, mon.n_cols, 60, regions=4, seed=7)
    calls = []
    mv = matted_views(scene, plan, seed=0, progress=calls.append)
    assert calls == [1, 1, 1, 1] and mv.matte_seconds > 0
    assert len(mv.views) == 2 and len(mv.ground_truth) == 2
    for v, gt in zip(mv.views, mv.ground_truth):
        assert v.in_point.dtype == torch.float32 and v.valid.shape == (32, 32)
        assert gt["depth"].shape == (32, 32) and gt["normal"].shape == (32, 32, 3)
        # the mattes see the object where the traced rays cross it twice
        both = (v.valid & gt["valid"]).sum()
        assert both >= 0.8 * gt["valid"].sum() and gt["valid"].sum() > 50
        # true normals in the object frame are unit vectors
        n = gt["normal"][gt["valid"]]
        torch.testing.assert_close(n.norm(dim=-1), torch.ones(n.shape[0]), atol=1e-4, rtol=0)
    # the back view is the front one turned by pi about the axis: the sphere looks the same
    assert abs(int(mv.ground_truth[0]["valid"].sum()) - int(mv.ground_truth[1]["valid"].sum())) <= 4
