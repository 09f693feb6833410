"""reconstruct(): convergence on a small sphere, the one-view ambiguity on the virtual lab, and
bad input (too few pixels, wrong calibration, NaN)."""

from __future__ import annotations

import math

import pytest
import torch

from torchrecon.errors import CalibrationError, ShapeError
from torchrecon.eval.geometry import surface_metrics
from torchrecon.surface import pnc
from torchrecon.surface.correspondences import RayCorrespondences
from torchrecon.surface.pnc import (
    PNCConfig,
    coupled_energy,
    initial_depths,
    progress_steps,
    reconstruct,
    reconstruct_pairs,
    single_view_energy,
)

SMALL = PNCConfig(
    strides=(2, 1),
    iters=(20, 20),
    search_rounds=1,
    search_inner=12,
    ior_init=1.45,
    denoise_window=0,
)


def _metrics(res, gts, sh):
    return surface_metrics(
        res.depth, res.pca_normals, res.snell_normals, res.valid,
        torch.stack([g.depth for g in gts]).to(res.depth),
        torch.stack([g.front_normal for g in gts]).to(res.depth),
        torch.stack([g.valid for g in gts]), res.ior, 1.5, sh.diameter,
    )  # fmt: skip


class TestReconstruct:
    def test_small_sphere_converges(self, sphere32):
        _, sh, gts, views = sphere32
        D0, _ = initial_depths(views)
        res = reconstruct(views, SMALL)
        m = _metrics(res, gts, sh)
        assert bool(torch.isfinite(res.depth).all()) and bool(torch.isfinite(res.points).all())
        assert m["n_pixels"] > 0.6 * views[0].n_valid * 2  # full 3x3 PCA windows only
        lv = pnc.PNCLevel.build(views, D0.median())
        e0 = coupled_energy(
            D0, torch.tensor(SMALL.ior_init, dtype=D0.dtype), lv, SMALL.smooth_weight
        )
        assert res.energy < 0.2 * float(e0[0])
        # 32 x 32 pixels (the ball is ~20 px wide): what this coarse grid reaches
        # reached here: rmse 0.45 % of the diameter, AAD 1.3 / 1.0 deg, IOR error 0.028
        assert m["depth_rmse_rel"] < 0.01
        assert m["aad_pca_deg"] < 2.0 and m["aad_snell_deg"] < 2.0
        assert m["ior_error"] < 0.05
        s = res.summary()
        assert s["solved_pixels"][0] == int(res.valid[0].sum())
        for v in (0, 1):  # the share of the silhouette solved, from the counts
            obj = int(views[v].object_mask.sum())
            assert s["coverage"][v] == pytest.approx(int(res.valid[v].sum()) / obj)
            assert 0.3 < s["coverage"][v] <= 1.0

    def test_float32_and_progress(self, sphere32):
        _, _, _, views = sphere32
        seen = []
        cfg = PNCConfig(strides=(1,), iters=(3,), search_rounds=0)
        res = reconstruct([v.to(dtype=torch.float32) for v in views], cfg, progress=seen.append)
        assert res.depth.dtype == torch.float32
        assert {"energy", "ior", "level"} <= set(seen[0])
        assert len(seen) == progress_steps(cfg)
        assert sum("phase" not in r for r in seen) == 3  # the level's iterations

    def test_progress_reports_every_phase(self, sphere32):
        """Every round of the coarse search and of the IOR refinement reports, not only the
        levels' iterations: a bar driven by ``progress`` never sits still through a phase."""
        _, _, _, views = sphere32
        seen = []
        cfg = PNCConfig(
            strides=(2, 1), iters=(2, 2), search_rounds=2, search_inner=2, refine_rounds=2,
            refine_inner=2,
        )  # fmt: skip
        reconstruct(views, cfg, progress=seen.append)
        assert len(seen) == progress_steps(cfg)
        phases = [r.get("phase", "descent") for r in seen]
        assert phases[:2] == ["IOR search", "IOR search"]
        assert phases.count("IOR refinement") == 2 * len(set(k % 2 for k in cfg.refine_levels))
        assert [r["round"] for r in seen if r.get("phase") == "IOR search"] == [1, 2]

    def test_stop_when_the_energy_stops_falling(self, sphere32):
        """With ``stop_tol`` a level ends once its energy has stalled for ``stop_patience``
        iterations: a tolerance no step can meet stops after exactly the patience."""
        _, _, _, views = sphere32
        seen = []
        cfg = PNCConfig(
            strides=(1,), iters=(12,), search_rounds=0, refine_levels=(), stop_tol=0.99,
            stop_patience=3,
        )  # fmt: skip
        reconstruct(views, cfg, progress=seen.append)
        assert len(seen) == 4  # the first step sets the best, then 3 without a 99 % fall
        seen.clear()
        reconstruct(views, cfg.replace(stop_tol=0.0), progress=seen.append)
        assert len(seen) == 12

    def test_lbfgs_polish_moves_the_depths(self, sphere32):
        """The L-BFGS polish gets a line-search budget: its steps change the depths and lower
        the energy (with one evaluation per step it never left the start)."""
        _, _, _, views = sphere32
        D0, radius = initial_depths(views)
        lv = pnc.PNCLevel.build(views, D0.median())
        cfg = PNCConfig(strides=(1,), iters=(0,), lbfgs_iters=(4,), search_rounds=0)
        prob = pnc._LevelProblem(D0, float(radius), lv, cfg, pnc._raw(1.45, D0))
        with torch.no_grad():
            e0 = float(prob.energy()[0])
        pnc._run_level(prob, 0, 1, 0, 4, [], None)
        with torch.no_grad():
            e1 = float(prob.energy()[0])
            moved = float((prob.depths() - D0).abs().max())
        assert e1 < 0.9 * e0
        assert moved > 1e-5  # metres

    def test_lbfgs_stage_records_the_unscaled_energy(self, sphere32):
        """The L-BFGS stage minimises the energy scaled by its start (the line search's
        tolerances are absolute), but the history and the progress records carry the energy
        itself: the first record equals the energy at the start to float precision."""
        _, _, _, views = sphere32
        D0, radius = initial_depths(views)
        lv = pnc.PNCLevel.build(views, D0.median())
        cfg = PNCConfig(strides=(1,), iters=(0,), lbfgs_iters=(3,), search_rounds=0)
        prob = pnc._LevelProblem(D0, float(radius), lv, cfg, pnc._raw(1.45, D0))
        with torch.no_grad():
            e0 = float(prob.energy()[0])
        hist, seen = [], []
        pnc._run_level(prob, 0, 1, 0, 3, hist, seen.append)
        assert len(seen) == 3 and hist
        assert all(r["optimizer"] == "lbfgs" for r in seen)
        # the records are energies (below the start), not the scaled values (about 1)
        assert all(0.0 < r["energy"] < 1.01 * e0 for r in seen)
        assert seen[-1]["energy"] < 0.9 * e0
        assert prob.scale == pytest.approx(1.0 / e0, rel=1e-4)

    @pytest.mark.parametrize("optimizer", ["adam", "lbfgs"])
    def test_inner_solve_lowers_the_energy(self, sphere32, optimizer):
        """A profile point's re-fit (coarse search, IOR refinement) by either optimiser lowers
        the energy at the index held and returns finite depths."""
        _, _, _, views = sphere32
        D0, radius = initial_depths(views)
        lv = pnc.PNCLevel.build(views, D0.median())
        cfg = PNCConfig(strides=(1,), iters=(0,), search_rounds=0)
        with torch.no_grad():
            n0 = torch.tensor(1.45).to(D0)
            e0 = float(coupled_energy(D0, n0, lv, cfg.smooth_weight, cfg.smooth_order)[0])
        E, D = pnc._inner_solve(D0, 1.45, float(radius), lv, cfg, 6, optimizer)
        assert bool(torch.isfinite(D).all())
        assert E < 0.9 * e0


class TestCrop:
    def test_crop_keeps_the_rays_of_every_pixel(self, sphere32):
        """A crop is a window of the image: the same pixel rays (principal point shifted), the
        same correspondences, and its subsampled grid is a window of the image's."""
        v = sphere32[3][0]
        c = v.crop(4, 30, 8, 28)
        assert c.shape == (26, 20)
        _, d = v.camera.rays(v.camera.pixel_grid().reshape(1, -1, 2))
        _, dc = c.camera.rays(c.camera.pixel_grid().reshape(1, -1, 2))
        assert torch.allclose(dc.reshape(26, 20, 3), d.reshape(32, 32, 3)[4:30, 8:28], atol=1e-12)
        assert torch.equal(c.in_point, v.in_point[4:30, 8:28])
        assert torch.equal(c.valid, v.valid[4:30, 8:28])
        s = c.subsample(2)
        assert torch.equal(s.valid, v.subsample(2).valid[2:15, 4:14])
        with pytest.raises(ShapeError, match="crop: expected"):
            v.crop(0, 40, 0, 10)

    def test_crop_boxes_cover_the_silhouette(self, sphere32):
        views = sphere32[3]
        for v, (y0, y1, x0, x1) in zip(views, pnc.crop_boxes(views, (4, 2, 1)), strict=True):
            assert y0 % 4 == 0 and x0 % 4 == 0
            ys, xs = torch.nonzero(v.object_mask, as_tuple=True)
            assert y0 <= int(ys.min()) and int(ys.max()) < y1
            assert x0 <= int(xs.min()) and int(xs.max()) < x1

    def test_cropped_smoothness_is_the_whole_grids(self):
        """On maps flat outside a crop, the cropped smoothness equals the whole grids'."""
        g = torch.Generator().manual_seed(0)
        D = torch.ones(2, 20, 24, dtype=torch.float64)
        D[:, 5:15, 6:18] += 0.01 * torch.rand(2, 10, 12, generator=g, dtype=torch.float64)
        fp = torch.tensor([1e-3, 2e-3], dtype=torch.float64)
        for order in (1, 2):
            whole = pnc.smoothness(D, fp, order)
            crop = pnc.smoothness(D[:, 3:17, 4:20], fp, order, full_shape=(20, 24))
            assert torch.allclose(crop, whole, rtol=1e-12)


class TestPairs:
    """Any number of view pairs in one call, each with its own image size: the same answers as
    separate calls (the single pair is the one-pair case)."""

    CFG = PNCConfig(strides=(1,), iters=(4,), search_rounds=1, search_inner=3, refine_inner=3)

    def test_two_pairs_in_one_call_match_two_calls(self, sphere32, ellipsoid32):
        sph = sphere32[3]
        ell = [v.subsample(2) for v in ellipsoid32[3]]  # 16 x 16: pairs of unequal size
        seen: list[dict] = []
        both = reconstruct_pairs([sph, ell], self.CFG, progress=seen.append)
        alone = [reconstruct(sph, self.CFG), reconstruct(ell, self.CFG)]
        assert [r.depth.shape for r in both] == [(2, 32, 32), (2, 16, 16)]
        for b, a in zip(both, alone, strict=True):
            assert torch.allclose(b.depth, a.depth, atol=1e-12)
            assert torch.allclose(b.snell_normals, a.snell_normals, atol=1e-12)
            assert b.ior == pytest.approx(a.ior, abs=1e-12) and b.counts == a.counts
            assert [h["energy"] for h in b.history] == pytest.approx(
                [h["energy"] for h in a.history], rel=1e-12
            )
        assert {r["pair"] for r in seen} == {0, 1} and seen[0]["pair"] == 0

    def test_errors_name_the_pair(self, sphere32):
        with pytest.raises(ShapeError, match="pair 1: views: expected 2 views"):
            reconstruct_pairs([sphere32[3], sphere32[3][:1]], self.CFG)
        with pytest.raises(ShapeError, match="init_depths: expected one entry per pair"):
            reconstruct_pairs([sphere32[3]], self.CFG, init_depths=[None, None])


@pytest.mark.slow
class TestOneViewAmbiguity:
    """The issue's claim, on the virtual lab: one view's PNC reaches the truth's energy far from
    the truth with the IOR drifting, while two coupled views are determined."""

    def test_single_view_ambiguous_coupled_determined(self):
        sim = pytest.importorskip("torchrecon.sim")
        scene = sim.load_scene(
            "configs/scenes/sphere_2pos.yaml",
            {
                "rig": {
                    "camera": {"width": 32, "height": 32, "fov_x": 0.25},
                    "turntable": {"axis_point": [0, 0, 0.1], "axis_dir": [0, 0, 1], "angles": [0.0, math.pi]},
                },
                "supersample": 1,
            },
        )  # fmt: skip
        f64 = torch.float64
        axp, axd = (
            torch.tensor([0.0, 0.0, 0.1], dtype=f64),
            torch.tensor([0.0, 0.0, 1.0], dtype=f64),
        )
        views, gts = [], []
        for a in (0.0, math.pi):
            tr = [scene.trace(0, k, a, dtype=f64) for k in (0, 1)]
            T_obj_world = torch.linalg.inv(scene.rig.turntable.transform(a, tr[0].back_point))
            views.append(
                RayCorrespondences.from_traces(
                    *tr, T_obj_world=T_obj_world, exact=True, axis_point=axp, axis_dir=axd
                )
            )
            gts.append(tr[0])
        c, g = views[0], gts[0]
        m = c.valid
        D0, _ = initial_depths(views)
        Df = torch.where(g.hit, g.depth, D0[0])
        tb = ((g.back_point - c.in_point) * c.in_dir).sum(-1)
        tb = torch.where(m, tb, tb[m].median().expand_as(tb))
        e_truth = float(single_view_energy(Df, tb, 1.5, c)[1]["E_pnc"])
        off = 0.015  # start 15 mm off: the front farther, the back nearer (a thinner object)
        x = (Df + off).requires_grad_(True)
        y = (tb - off).requires_grad_(True)
        r = torch.tensor(math.log(0.5), dtype=f64, requires_grad=True)
        opt = torch.optim.Adam([{"params": [x, y], "lr": 3e-4}, {"params": [r], "lr": 0.02}])
        for _ in range(200):
            opt.zero_grad()
            E, info = single_view_energy(x, y, 1 + torch.exp(r), c)
            E.backward()
            opt.step()
        e_single = float(info["E_pnc"])
        err_single = float((x.detach() - g.depth)[m].abs().mean())
        ior_single = float(1 + torch.exp(r.detach()))
        # one view: the truth's energy level, centimetres away, the IOR far from 1.5
        assert e_single < 1.2 * e_truth
        assert err_single > 0.01
        assert abs(ior_single - 1.5) > 0.3
        # two views: the same displacement costs a lot
        Dt = torch.stack([torch.where(gg.hit, gg.depth, D0[k]) for k, gg in enumerate(gts)])
        lv = pnc.PNCLevel.build(views, Dt[0].median())
        n = torch.tensor(1.5, dtype=f64)
        e_c_truth = float(coupled_energy(Dt, n, lv, 0.0)[1].E_pnc)
        lv.reset_cache()
        e_c_off = float(coupled_energy(Dt + off, n, lv, 0.0)[1].E_pnc)
        assert e_c_off > 3 * e_c_truth
        # and the coupled energy rises all the way along the displacement
        prof = []
        for frac in (0.25, 0.5, 0.75):
            lv.reset_cache()
            prof.append(float(coupled_energy(Dt + frac * off, n, lv, 0.0)[1].E_pnc))
        assert e_c_truth < prof[0] < prof[1] < prof[2] < e_c_off
        # and the drifted IOR is rejected by the coupled energy at the true geometry
        lv.reset_cache()
        e_c_ior = float(coupled_energy(Dt, torch.tensor(ior_single, dtype=f64), lv, 0.0)[1].E_pnc)
        assert e_c_ior > 3 * e_c_truth


class TestBadInput:
    def test_one_view(self, sphere32):
        with pytest.raises(ShapeError, match="expected 2 views"):
            reconstruct(sphere32[3][:1])

    def test_too_few_valid_pixels(self, sphere32):
        _, _, _, views = sphere32
        v = views[1]
        keep = torch.zeros_like(v.valid)
        keep[16, 16] = True
        few = RayCorrespondences(v.camera, v.in_point, v.in_dir, v.valid & keep, v.object_mask)
        with pytest.raises(ShapeError, match="view 1: expected at least 30 valid"):
            reconstruct([views[0], few])

    def test_views_of_different_objects(self, sphere32, ellipsoid32):
        # the back view's rays come from another rig pose: they never meet the front surface
        _, _, _, views = sphere32
        other = ellipsoid32[3][0]
        T = torch.eye(4, dtype=torch.float64)
        T[0, 3] = 0.25
        cam = type(other.camera)(other.camera.K, T @ other.camera.T_world_cam, 32, 32)
        moved = RayCorrespondences(
            cam, other.in_point + T[:3, 3], other.in_dir, other.valid, other.object_mask,
            axis_point=views[0].axis_point, axis_dir=views[0].axis_dir,
        )  # fmt: skip
        with pytest.raises(CalibrationError, match="never meet"):
            reconstruct([views[0], moved], PNCConfig(iters=(1, 1, 1), search_rounds=0))

    def test_nan_inputs_are_masked_never_nan_out(self, sphere32):
        _, _, _, views = sphere32
        v = views[0]
        p = v.in_dir.clone()
        ys, xs = torch.nonzero(v.valid, as_tuple=True)
        p[ys[::7], xs[::7]] = float("nan")
        bad = RayCorrespondences(
            v.camera, v.in_point, p, v.valid.clone(), v.object_mask, axis_point=v.axis_point,
            axis_dir=v.axis_dir,
        )  # fmt: skip
        assert bad.counts["nan"] == len(ys[::7])
        res = reconstruct([bad, views[1]], PNCConfig(strides=(1,), iters=(5,), search_rounds=0))
        assert bool(torch.isfinite(res.depth).all())
        assert bool(torch.isfinite(res.snell_normals).all())
        assert not bool(res.valid[0][ys[::7], xs[::7]].any())
        assert res.counts[0]["nan"] == len(ys[::7])

    def test_ior_range_that_excludes_the_solution(self, sphere32):
        """The true index is 1.5: a search confined below it ends on the bound, and says so."""
        cfg = SMALL.replace(ior_init=1.3, ior_range=(1.2, 1.35), search_ior=0.06)
        with pytest.raises(CalibrationError, match=r"optimum sits on the bound 1.35 of ior_range"):
            reconstruct(sphere32[3], cfg)
        with pytest.raises(ShapeError, match="ior_range: expected 1 < low < high"):
            PNCConfig(ior_range=(1.5, 1.6))

    def test_bad_config(self, sphere32):
        with pytest.raises(ShapeError, match="one iteration count per stride"):
            reconstruct(sphere32[3], PNCConfig(strides=(2, 1), iters=(3,)))
        with pytest.raises(ShapeError, match="ior_init"):
            reconstruct(sphere32[3], PNCConfig(ior_init=0.9))
        with pytest.raises(ShapeError, match="init"):
            reconstruct(sphere32[3], PNCConfig(init="cube"))
        with pytest.raises(ShapeError, match="denoise_window"):
            reconstruct(sphere32[3], PNCConfig(denoise_window=4))

    def test_config_checks_itself(self):
        # on construction, and again in reconstruct() for fields set afterwards
        for kw, msg in (
            ({"lbfgs_iters": (1,)}, "one L-BFGS iteration count per stride"),
            ({"strides": (0,), "iters": (3,)}, "strides: expected strides >= 1"),
            ({"smooth_order": 3}, "smooth_order: expected 1 or 2"),
            ({"history_every": 0}, "history_every: expected a count >= 1"),
            ({"stop_tol": 1.0}, "stop_tol, stop_patience"),
            ({"stop_patience": 0}, "stop_tol, stop_patience"),
            ({"refine_method": "newton"}, "refine_method: expected 'profile', 'secant'"),
            ({"secant_steps": -1}, "secant_rounds, secant_steps"),
            ({"search_optimizer": "sgd"}, "search_optimizer: expected 'adam' or 'lbfgs'"),
            ({"refine_optimizer": "sgd"}, "refine_optimizer: expected 'adam' or 'lbfgs'"),
            ({"lbfgs_max_eval": 0}, "lbfgs_max_eval: expected a count >= 1"),
        ):
            with pytest.raises(ShapeError, match=msg):
                PNCConfig(**kw)
        cfg = PNCConfig()
        cfg.ior_init = 1.0
        with pytest.raises(ShapeError, match="ior_init"):
            reconstruct([], cfg)


def test_fast_preset_is_the_documented_schedule():
    """configs/surface/fast.yaml loads as PNCConfig and changes exactly the fields the docs
    name (the refinement on the stride-2 level, its step, a fourth search round)."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "configs" / "surface" / "fast.yaml"
    cfg = PNCConfig.from_yaml(path)
    base = PNCConfig()
    changed = {k for k, v in cfg.to_dict().items() if base.to_dict()[k] != v}
    assert changed == {"refine_levels", "refine_lr_scale", "search_rounds"}
    assert cfg.refine_levels == (-2,) and cfg.search_rounds == base.search_rounds + 1
    assert cfg.refine_lr_scale > base.refine_lr_scale
    # the refinement runs on the second-finest level of the default strides
    assert {k % len(cfg.strides) for k in cfg.refine_levels} == {len(cfg.strides) - 2}


def test_denoise11_preset_changes_only_the_window():
    """configs/surface/denoise11.yaml loads as PNCConfig and changes only the denoising window
    (an odd window the settings accept, wider than the default)."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "configs" / "surface" / "denoise11.yaml"
    cfg = PNCConfig.from_yaml(path)
    base = PNCConfig()
    changed = {k for k, v in cfg.to_dict().items() if base.to_dict()[k] != v}
    assert changed == {"denoise_window"}
    assert cfg.denoise_window == 11 > base.denoise_window


def test_auto_preset_changes_only_the_window():
    """configs/surface/auto.yaml: the object-size denoising window, nothing else."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "configs" / "surface" / "auto.yaml"
    cfg = PNCConfig.from_yaml(path)
    base = PNCConfig()
    changed = {k for k, v in cfg.to_dict().items() if base.to_dict()[k] != v}
    assert changed == {"denoise_window"} and cfg.denoise_window == "auto"
    assert base.denoise_window == 7


@pytest.mark.slow
def test_converged_preset_matches_the_profile_path_at_64px():
    """configs/surface/converged.yaml against the default schedule on the exact 64 px sphere
    (float64, one pair): at least as close to the true index as the default's profile search
    and no worse in depth. Reached (float64): the default 1.4916, 0.37 % of the diameter; the
    preset 1.4929, 0.11 %. The margins are a fifth of the default's figures."""
    from pathlib import Path

    from torchrecon.surface.synthetic import view_correspondences

    from .conftest import make_scene

    rig, sh, gts = make_scene("sphere", 64)
    views = [view_correspondences(g, rig) for g in gts]
    path = Path(__file__).resolve().parents[2] / "configs" / "surface" / "converged.yaml"
    pre = PNCConfig.from_yaml(path).replace(denoise_window=0)
    base = PNCConfig(denoise_window=0)
    r_p, r_c = reconstruct(views, base), reconstruct(views, pre)
    m_p, m_c = _metrics(r_p, gts, sh), _metrics(r_c, gts, sh)
    assert m_c["ior_error"] <= m_p["ior_error"] + 0.2 * m_p["ior_error"]
    assert m_c["depth_rmse_rel"] <= 1.2 * m_p["depth_rmse_rel"]
    # the full-resolution grid sees only the polish: no Adam record at stride 1
    assert not [h for h in r_c.history if h.get("stride") == 1 and h["optimizer"] == "adam"]
    assert sum(h["optimizer"] == "refine_converged" for h in r_c.history) == pre.refine_rounds


def _converged_preset(name: str, more: frozenset[str] = frozenset()) -> tuple[PNCConfig, PNCConfig]:
    """The preset ``configs/surface/NAME`` and the defaults; asserts that it changes exactly the
    fields of the converged refinement's schedule (and ``more``)."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "configs" / "surface" / name
    cfg = PNCConfig.from_yaml(path)
    base = PNCConfig()
    changed = {k for k, v in cfg.to_dict().items() if base.to_dict()[k] != v}
    assert changed == {"refine_method", "refine_levels", "refine_rounds", "iters",
                       "converged_polish"} | more  # fmt: skip
    return cfg, base


def test_converged_preset_is_the_documented_schedule():
    """configs/surface/converged.yaml loads as PNCConfig and changes exactly the fields the
    docs name (the converged refinement on the stride-2 level, two rounds, the finest level's
    Adam replaced by the L-BFGS polish)."""
    cfg, _ = _converged_preset("converged.yaml")
    assert cfg.refine_method == "converged" and cfg.iters[-1] == 0 and cfg.converged_polish > 0
    assert {k % len(cfg.strides) for k in cfg.refine_levels} == {len(cfg.strides) - 2}


def test_converged64_preset_is_the_documented_schedule():
    """configs/surface/converged64.yaml: the converged refinement on the coarsest level, no
    Adam on the finer two, each of them polished at the index found."""
    from torchrecon.surface import pnc

    cfg, base = _converged_preset("converged64.yaml")
    assert cfg.refine_method == "converged" and tuple(cfg.refine_levels) == (0,)
    assert cfg.iters[0] == base.iters[0] and cfg.iters[1:] == (0, 0)
    assert [li for li in range(3) if pnc._polishes(cfg, li)] == [1, 2]


def test_converged64r_preset_is_the_documented_schedule():
    """configs/surface/converged64r.yaml: converged64's refinement on the coarsest level, one
    short round on the stride-2 level (its own rounds and half-width), the finest polished."""
    from torchrecon.surface import pnc

    more = frozenset({"refine_rounds_later", "refine_ior_later"})
    cfg, base = _converged_preset("converged64r.yaml", more)
    assert cfg.refine_method == "converged" and tuple(cfg.refine_levels) == (0, 1)
    assert cfg.iters[0] == base.iters[0] and cfg.iters[1:] == (0, 0)
    assert [li for li in range(3) if pnc._polishes(cfg, li)] == [2]
    assert pnc._level_rounds(cfg, 0) == (2, cfg.refine_ior)
    assert pnc._level_rounds(cfg, 1) == (1, 0.0025)


def test_quick64r_preset_is_converged64r_with_the_measured_cuts():
    """configs/surface/quick64r.yaml: converged64r's schedule with the packed L-BFGS on its
    smooth energy, one pair's two round points packed and the finest grid's polish at 20
    steps (the index decided before it); nothing else changed."""
    from pathlib import Path

    from torchrecon.surface import pnc

    root = Path(__file__).resolve().parents[2] / "configs" / "surface"
    more = frozenset({"refine_rounds_later", "refine_ior_later", "polish_iters", "packed_lbfgs",
                      "packed_lbfgs_cast_tol", "converged_pack_points"})  # fmt: skip
    cfg, _ = _converged_preset("quick64r.yaml", more)
    ref = PNCConfig.from_yaml(root / "converged64r.yaml")
    diff = {k for k, v in cfg.to_dict().items() if ref.to_dict()[k] != v}
    assert diff == {"polish_iters", "packed_lbfgs", "packed_lbfgs_cast_tol",
                    "converged_pack_points"}  # fmt: skip
    assert cfg.packed_lbfgs and cfg.converged_pack_points and cfg.packed_lbfgs_cast_tol == 1e-5
    assert [cfg.polish_steps(li) for li in range(3)] == [0, 0, 20]
    assert [li for li in range(3) if pnc._polishes(cfg, li)] == [2]


def test_quick64r1_preset_is_quick64r_with_one_64px_round():
    """configs/surface/quick64r1.yaml: quick64r.yaml with one converged round on the 64 x 64
    grid (refine_rounds 1, the default's count) instead of two; the 128 x 128 round and the
    polish unchanged; nothing else changed."""
    from pathlib import Path

    from torchrecon.surface import pnc

    root = Path(__file__).resolve().parents[2] / "configs" / "surface"
    cfg = PNCConfig.from_yaml(root / "quick64r1.yaml")
    ref = PNCConfig.from_yaml(root / "quick64r.yaml")
    diff = {k for k, v in cfg.to_dict().items() if ref.to_dict()[k] != v}
    assert diff == {"refine_rounds"}
    assert pnc._level_rounds(cfg, 0) == (1, cfg.refine_ior)
    assert pnc._level_rounds(cfg, 1) == pnc._level_rounds(ref, 1) == (1, 0.0025)
    assert [cfg.polish_steps(li) for li in range(3)] == [0, 0, 20]
