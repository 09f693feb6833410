"""A surface-stage preset laid over the pairs' schedule (pairs.preset_pnc)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import yaml

from torchrecon.errors import TorchreconError
from torchrecon.fullmodel.pairs import PairSettings, pair_pnc, pair_point_clouds, preset_pnc
from torchrecon.surface import PNCConfig

CONVERGED = Path(__file__).resolve().parents[2] / "configs" / "surface" / "converged.yaml"


def test_the_converged_preset_fitted_to_the_pairs_two_levels():
    preset = yaml.safe_load(CONVERGED.read_text())
    cfg = preset_pnc(preset)
    # the preset's three levels (4, 2, 1; iters 100, 60, 0) on the pairs' (2, 1): the first
    # level kept takes the dropped one's count; refine at -2 stays the stride-2 level
    assert cfg.strides == (2, 1) and cfg.iters == (100, 0)
    assert cfg.refine_levels == (-2,) and cfg.refine_levels[0] % 2 == 0
    assert cfg.refine_method == "converged" and cfg.refine_rounds == 2
    assert cfg.converged_polish == 40
    # what the preset does not name stays the pairs'
    base = pair_pnc()
    assert cfg.robust_scale == base.robust_scale == 1e-4
    assert cfg.denoise_window == base.denoise_window
    assert cfg.search_rounds == base.search_rounds
    # the same as the surface stage's own reading of the file, less its coarsest level
    own = PNCConfig.from_yaml(CONVERGED)
    assert own.strides == (4, 2, 1) and own.iters[1:] == (60, 0) and cfg.iters[0] == own.iters[0]
    assert own.refine_method == cfg.refine_method and own.refine_levels == cfg.refine_levels


def test_a_preset_without_levels_keeps_the_pairs_levels_and_one_with_strides_its_own():
    cfg = preset_pnc({"refine_rounds": 3, "robust_scale": 0.0})
    assert cfg.strides == (2, 1) and cfg.iters == (100, 60)
    assert cfg.refine_rounds == 3 and cfg.robust_scale == 0.0
    own = preset_pnc({"strides": [4, 2, 1], "iters": [10, 20, 30]})
    assert own.strides == (4, 2, 1) and own.iters == (10, 20, 30)
    # per-level lbfgs iterations are fitted like the iterations
    lb = preset_pnc({"iters": [5, 6, 7], "lbfgs_iters": [1, 2, 3]})
    assert lb.iters == (5, 7) and lb.lbfgs_iters == (1, 3)
    assert preset_pnc({}) == pair_pnc()
    # the file's header is not a field
    assert preset_pnc({"format": "x", "version": 1, "refine_rounds": 2}).refine_rounds == 2


def test_a_bad_preset_is_one_clear_line():
    with pytest.raises(TorchreconError) as e:
        preset_pnc({"refine_round": 2}, where="my.yaml")
    msg = str(e.value)
    assert "my.yaml" in msg and "refine_round" in msg and "\n" not in msg
    with pytest.raises(TorchreconError) as e:
        preset_pnc({"iters": [1, 2]}, where="my.yaml")  # two counts for three levels
    assert "my.yaml" in str(e.value) and "\n" not in str(e.value)
    base = PNCConfig(strides=(3, 1), iters=(5, 5))
    with pytest.raises(TorchreconError) as e:
        preset_pnc({"iters": [1, 2, 3]}, base, "my.yaml")
    msg = str(e.value)
    assert "my.yaml" in msg and "(3, 1)" in msg and "(4, 2, 1)" in msg and "\n" not in msg


def test_the_pairs_solved_with_the_converged_preset_find_the_surface_and_the_index():
    # a small capture: 12 views of 32 px of the convex scene (index 1.5), exact correspondences
    import numpy as np
    from scipy.spatial import cKDTree

    from torchrecon.fullmodel.simulated import simulate_turntable, turntable_scene_path

    sim = simulate_turntable(str(turntable_scene_path("convex")), n_views=12, size=32)
    preset = yaml.safe_load(CONVERGED.read_text())
    s = PairSettings(n_pairs=1, max_residual=None, pnc=preset_pnc(preset))
    threads = torch.get_num_threads()
    # one thread: two cost this test 167 s of CPU on a loaded machine, one 29 s
    torch.set_num_threads(1)
    try:
        pts = pair_point_clouds(sim.views.correspondences, s)
    finally:
        torch.set_num_threads(threads)
    assert pts.points.shape[0] > 200 and torch.isfinite(pts.points).all()
    # reached: index 1.528, the points' median distance to the truth 0.49 mm (p90 0.94 mm) on
    # an object 144 mm across (the default schedule: 1.515, 0.47 mm)
    assert abs(pts.median_ior - float(sim.ior)) < 0.04
    d, _ = cKDTree(np.asarray(sim.mesh.sample(100000))).query(pts.points.double().numpy())
    assert 1e3 * float(np.median(d)) < 0.75 and 1e3 * float(np.quantile(d, 0.9)) < 1.5
