"""Benchmark of the surface stage (position-normal consistency) on analytic glass shapes.

For each shape (sphere: the paper's synthetic test; a tilted tri-axial ellipsoid; an
asymmetric star-shaped blob) and each input kind

- ``exact``: correspondences from exact screen points (two-refraction tracer, float64), not
  denoised (``denoise_window=0``),
- ``noisy``: the same with Gaussian noise of 0.5 monitor pixels on every screen point, denoised
  by the default 7 x 7 local quadratic fit (``--config configs/surface/auto.yaml``: the window
  that follows the object's size; the window used is printed),
- ``e2e``: end to end from the matting stage (virtual lab frames -> mattes -> screen points),

it reconstructs both surfaces and the IOR from a front and a back view (object turned by pi),
then prints a table (figure, value, target), writes JSON and error-map PNGs.

    python tools/bench_surface.py --out bench_out/surface            # 256 x 256, all cases
    python tools/bench_surface.py --quick                            # 96 x 96, sphere only
    python tools/bench_surface.py --shapes sphere --inputs exact --batch 8   # + time per pair
    python tools/bench_surface.py --config configs/surface/fast.yaml         # the "fast" preset
    python tools/bench_surface.py --config configs/surface/converged.yaml    # converged IOR profile

``--batch N`` adds rows with the CPU and wall time per pair of ``reconstruct_pairs`` on ``N``
pairs (the first shape turned over a half turn, exact input), solved one after the other and
packed into one problem in the same run, the worst pair's accuracy, and the process's peak
memory after each (``--shared-ior``: one index for all pairs, packed only; ``--batch-modes
workers --workers 2``: the pairs split over two one-thread processes, ``PNCConfig.pair_workers``,
their CPU counted).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from torchrecon.config import deep_merge, load_yaml_mapping, parse_overrides
from torchrecon.eval.geometry import surface_metrics
from torchrecon.fileio import atomic_write_json
from torchrecon.surface import pnc
from torchrecon.surface.pnc import PNCConfig, PNCLevel, reconstruct
from torchrecon.surface.synthetic import SHAPES, SyntheticRig, trace_view, view_correspondences

TARGETS = {
    "exact": {
        "depth_rmse_rel": 0.002,
        "aad_pca_deg": 1.0,
        "aad_snell_deg": 1.0,
        "ior_error": 0.005,
    },
    "noisy": {"depth_rmse_rel": 0.01, "aad_pca_deg": 3.0, "aad_snell_deg": 3.0, "ior_error": 0.02},
    "e2e": {"depth_rmse_rel": 0.01, "aad_pca_deg": 3.0, "aad_snell_deg": 3.0, "ior_error": 0.02},
}
TIME_TARGET_S = 120.0


def _error_maps(path: Path, res, views, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(10, 6.4))
    for v in range(2):
        gt = views[v]
        m = (res.valid[v] & gt.valid).numpy()
        derr = np.where(m, (res.depth[v] - gt.depth.to(res.depth)).abs().numpy() * 1e3, np.nan)

        def ang(n, gt=gt, m=m):
            c = (n * gt.front_normal.to(n)).sum(-1).abs().clamp(max=1.0)
            return np.where(m, torch.rad2deg(torch.acos(c)).numpy(), np.nan)

        for j, (img, lab) in enumerate(
            ((derr, "|depth error| (mm)"), (ang(res.pca_normals[v]), "PCA normal error (deg)"),
             (ang(res.snell_normals[v]), "Snell normal error (deg)"))
        ):  # fmt: skip
            ax = axes[v, j]
            im = ax.imshow(img, cmap="magma")
            ax.set_title(f"{'front' if v == 0 else 'back'} view: {lab}", fontsize=8)
            ax.axis("off")
            fig.colorbar(im, ax=ax, fraction=0.046)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=80)
    plt.close(fig)
    os.replace(tmp, path)


PHASES = {
    "thickness_start": "thickness start",
    "global_search_packed": "coarse search (packed)",
    "global_search": "coarse search",
    "_run_level": "levels' Adam",
    "refine_ior_packed": "IOR refinement (packed)",
    "refine_ior": "IOR refinement",
    "refine_ior_secant": "IOR refinement (secant)",
    "refine_ior_converged": "IOR refinement (converged)",
    "polish_depths": "polish at the index found",
}


def _profiled(views, cfg: PNCConfig):
    """``reconstruct`` under ``cProfile`` with a CPU clock: the result and the CPU seconds of
    each phase of the schedule (cumulative; the profiler's per-call cost inflates small ops)."""
    import cProfile
    import pstats

    pr = cProfile.Profile(time.process_time)
    pr.enable()
    try:
        res = reconstruct(views, cfg)
    finally:
        pr.disable()
    phases: dict[str, float] = {}
    for (f, _, name), (_, _, _, cum, _) in pstats.Stats(pr).stats.items():  # type: ignore[attr-defined]
        if name in PHASES and "surface" in f:
            phases[PHASES[name]] = phases.get(PHASES[name], 0.0) + cum
    if "coarse search" in phases and "coarse search (packed)" in phases:
        phases.pop("coarse search")  # the packed search runs inside it
    if "IOR refinement" in phases and "IOR refinement (packed)" in phases:
        phases.pop("IOR refinement")
    return res, phases


def _ior_trail(history: list[dict]) -> list[dict]:
    """The index after each round of the coarse search and of the IOR refinement (and the
    converged refinement's solved profile points: index, energy, slope), from the history."""
    keep = (
        "search",
        "refine_ior",
        "refine_converged",
        "refine_joint",
        "refine_secant",
        "refine_final",
    )
    out = []
    for h in history:
        if h.get("optimizer") in keep:
            rec = {"phase": h["optimizer"], "round": h["iter"], "ior": h["ior"]}
            if "profile" in h:
                rec["profile"] = [list(map(float, p)) for p in h["profile"]]
            out.append(rec)
    return out


def _window_used(cfg: PNCConfig, res) -> int:
    """The denoising window a run used (the one ``"auto"`` chose, recorded in the counts)."""
    if cfg.denoise_window == "auto":
        return int(next(c["denoise_window"] for c in res.counts if "denoise_window" in c))
    return int(cfg.denoise_window)


def _noise_used(res) -> int | None:
    """The pair's measured screen-point noise (micrometres) that ``"auto"`` recorded."""
    return next((int(c["denoise_noise_um"]) for c in res.counts if "denoise_noise_um" in c), None)


def _input_views(shape_name: str, kind: str, size: int, seed: int) -> list:
    """The front/back correspondences of one benchmark input (float32), as the rows use them."""
    if kind == "e2e":
        from torchrecon.surface.matted_views import matted_views

        scene, plan = _e2e_scene(size)
        return matted_views(scene, plan, seed).views
    rig = SyntheticRig(width=size, height=size)
    gts = [trace_view(SHAPES[shape_name](), rig, 1.5, a) for a in (0.0, math.pi)]
    gen = torch.Generator().manual_seed(seed)
    noise = 0.5 if kind == "noisy" else 0.0
    views = [view_correspondences(g, rig, noise_px=noise, generator=gen) for g in gts]
    return [v.to(dtype=torch.float32) for v in views]


def measure_noise(shape_name: str, kind: str, size: int, cfg: PNCConfig, seed: int) -> dict:
    """The measured screen-point noise of one input (``PNCConfig.denoise_noise``: the 7 x 7
    fit's median residual of the incident-ray points, per view, mm) and the windows ``"auto"``
    picks from the size alone and from the size and the noise (``cfg``'s rule fields)."""
    from torchrecon.surface.denoise import fit_noise

    views = _input_views(shape_name, kind, size, seed)
    masks, points = [v.valid for v in views], [v.in_point for v in views]
    deg = int(cfg.denoise_degree)
    per_view = [fit_noise(p, m, 7, deg) * 1e3 for m, p in zip(masks, points, strict=True)]
    auto = cfg.replace(denoise_window="auto")
    return {
        "shape": shape_name, "input": kind, "size": size, "noise_mm": per_view,
        "window_size_rule": auto.replace(denoise_noise_min=0.0).denoise_window_for(masks),
        "window_size_and_noise": auto.denoise_window_for(masks, points),
    }  # fmt: skip


def run_case(
    shape_name: str, kind: str, size: int, cfg: PNCConfig, seed: int, out: Path,
    profile: bool = False,
) -> dict:  # fmt: skip
    rig = SyntheticRig(width=size, height=size)
    shape = SHAPES[shape_name]()
    t0 = time.perf_counter()
    gts = [trace_view(shape, rig, 1.5, a) for a in (0.0, math.pi)]
    t_trace = time.perf_counter() - t0
    if kind == "exact":
        views = [view_correspondences(g, rig) for g in gts]
    elif kind == "noisy":
        gen = torch.Generator().manual_seed(seed)
        views = [view_correspondences(g, rig, noise_px=0.5, generator=gen) for g in gts]
    else:
        raise ValueError(kind)
    views = [v.to(dtype=torch.float32) for v in views]
    if kind == "exact":
        # nothing to denoise in exact correspondences (the fit's truncation error would be the
        # only change, docs/surface.md); measured and noisy input keep the default
        cfg = dataclasses.replace(cfg, denoise_window=0)
    t0, c0 = time.perf_counter(), time.process_time()
    if profile:
        res, phases = _profiled(views, cfg)
    else:
        res, phases = reconstruct(views, cfg), None
    t_rec, c_rec = time.perf_counter() - t0, time.process_time() - c0
    depth_true = torch.stack([g.depth for g in gts]).float()
    n_true = torch.stack([g.front_normal for g in gts]).float()
    v_true = torch.stack([g.valid for g in gts])
    met = surface_metrics(
        res.depth, res.pca_normals, res.snell_normals, res.valid, depth_true, n_true, v_true,
        res.ior, 1.5, shape.diameter,
    )  # fmt: skip
    # back points against the true back surface (what the front camera cannot see directly)
    bt = torch.stack([g.back_point for g in gts]).float()
    mb = res.back_valid & v_true
    met["back_point_rmse_rel"] = float(
        ((res.back_points - bt).norm(dim=-1)[mb].pow(2).mean().sqrt()) / shape.diameter
    )
    met.update(
        shape=shape_name, input=kind, size=size, diameter_m=shape.diameter, ior=res.ior,
        time_s=t_rec, cpu_s=c_rec, trace_s=t_trace, energy=res.energy, counts=res.counts,
        coverage=min((c for c in res.coverage() if c is not None), default=math.nan),
        init_scale=next((h["init_scale"] for h in res.history if "init_scale" in h), None),
        phases_cpu_s=phases, denoise_window=_window_used(cfg, res),
        denoise_noise_um=_noise_used(res),
        ior_trail=_ior_trail(res.history),
    )  # fmt: skip
    _error_maps(out / f"errors_{shape_name}_{kind}.png", res, gts, f"{shape_name}, {kind} input")
    return met


def evaluation_cost(
    shape_name: str, size: int, cfg: PNCConfig, reps: int = 12, variants: Sequence[str] = ()
) -> list[dict]:
    """CPU per evaluation of the packed energy with its gradient (one problem, exact input,
    float32) on each level of ``cfg.strides``, as a solve evaluates it (the PCA windows fixed,
    the term masks frozen, warm ray casts, ``packed_lbfgs_cast_tol``): the ATen ops of one
    evaluation (forward and backward, counted by a dispatch mode) and the median CPU of
    ``reps`` pairs of evaluations, for ``cfg`` and for ``cfg`` with each boolean field of
    ``variants`` on, the variants alternated in this process (the same load for each); the
    energy's and the gradient's largest relative change against ``cfg``."""
    from torch.utils._python_dispatch import TorchDispatchMode

    from torchrecon.surface import packed

    class _Count(TorchDispatchMode):
        def __init__(self) -> None:
            super().__init__()
            self.n = 0

        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            self.n += 1
            return func(*args, **(kwargs or {}))

    views = pnc._prepare_views(
        _input_views(shape_name, "exact", size, 0), cfg.replace(denoise_window=0)
    )
    D_full, rad = pnc._start_depths(views, cfg, None)
    cfgs = {"config": cfg, **{v: cfg.replace(**{v: True}) for v in variants}}
    out = []
    for stride in cfg.strides:
        corr = pnc._level_views(views, int(stride))
        D = F.interpolate(D_full[None], size=corr[0].shape, mode="bilinear", align_corners=True)[0]
        lv = PNCLevel.build(corr, D.median(), cfg.pca_min_valid)
        probs = {}
        for name, c in cfgs.items():
            plv = packed.PackedLevel.from_levels([lv])
            plv.cast_tol = float(c.packed_lbfgs_cast_tol)
            prob = packed._PackedProblem(
                D[None], torch.tensor([rad], dtype=D.dtype), plv, c, torch.stack([pnc._raw(1.5, D)])
            )
            plv.fix_select(c.window)
            prob.freeze_masks()
            probs[name] = prob

        def ev(prob) -> tuple[torch.Tensor, tuple[torch.Tensor, ...]]:
            E, _ = prob.energy()
            return E.detach(), torch.autograd.grad(E.sum(), prob.xs)

        first = {k: (ev(p), ev(p))[1] for k, p in probs.items()}  # warm casts, then measured
        ops = {}
        for k, p in probs.items():
            with _Count() as cnt:
                ev(p)
            ops[k] = cnt.n
        times: dict[str, list[float]] = {k: [] for k in probs}
        for _ in range(reps):
            for k, p in probs.items():
                c0 = time.process_time()
                ev(p)
                ev(p)
                times[k].append((time.process_time() - c0) / 2)
        E0, g0 = first["config"]
        for k in probs:
            E, g = first[k]
            out.append({
                "grid": list(corr[0].shape), "variant": k, "ops": ops[k],
                "cpu_ms": 1e3 * sorted(times[k])[len(times[k]) // 2],
                "energy_rel_change": float((E - E0).abs().max() / E0.abs().max()),
                "grad_rel_change": max(float((a - b).abs().max() / b.abs().max()) for a, b in zip(g, g0, strict=True)),
            })  # fmt: skip
    return out


def run_batch(
    shape_name: str, size: int, cfg: PNCConfig, n_pairs: int, shared_ior: bool = False,
    modes: tuple[str, ...] = ("sequential", "packed"), workers: int = 2,
) -> dict:  # fmt: skip
    """CPU time per pair of :func:`reconstruct_pairs` on ``n_pairs`` front/back pairs (the
    shape turned by ``pi k / n_pairs`` between pairs; exact input), the pairs solved one after
    the other (``pack=False``), packed into one problem (``pack=True``) and split over
    ``workers`` one-thread processes (``PNCConfig.pair_workers``, each share packed; the CPU
    counts the workers' too) in the same run, the accuracy of every pair and the process's
    peak memory after each (the workers': their largest)."""
    import resource

    from torchrecon.surface.pnc import reconstruct_pairs

    rig = SyntheticRig(width=size, height=size)
    shape = SHAPES[shape_name]()
    pairs, truths = [], []
    for k in range(n_pairs):
        a = 2 * math.pi * k / max(n_pairs, 1) / 2  # front angles over a half turn
        gts = [trace_view(shape, rig, 1.5, a0) for a0 in (a, a + math.pi)]
        pairs.append([view_correspondences(g, rig).to(dtype=torch.float32) for g in gts])
        truths.append(gts)
    c = dataclasses.replace(cfg, denoise_window=0)
    out: dict = {"shape": shape_name, "size": size, "pairs": n_pairs, "shared_ior": shared_ior}

    def kids() -> tuple[float, float]:
        r = resource.getrusage(resource.RUSAGE_CHILDREN)
        return r.ru_utime + r.ru_stime, r.ru_maxrss / 2**20

    for mode, pack in (("sequential", False), ("packed", True), ("workers", None)):
        if mode not in modes or (mode != "packed" and shared_ior):
            continue  # one index for all pairs needs the packed schedule, in one process
        t0, c0, k0 = time.perf_counter(), time.process_time(), kids()[0]
        # one after the other: the profile points too (pack=False), as before packing
        cm = c if pack is not False else dataclasses.replace(c, pack=False)
        if mode == "workers":
            cm = dataclasses.replace(cm, pair_workers=int(workers))
        res = reconstruct_pairs(pairs, cm, shared_ior=shared_ior, pack=pack)
        t, cpu = time.perf_counter() - t0, time.process_time() - c0 + kids()[0] - k0
        mets = []
        for r, gts in zip(res, truths, strict=True):
            m = surface_metrics(
                r.depth, r.pca_normals, r.snell_normals, r.valid,
                torch.stack([g.depth for g in gts]).float(),
                torch.stack([g.front_normal for g in gts]).float(),
                torch.stack([g.valid for g in gts]), r.ior, 1.5, shape.diameter,
            )  # fmt: skip
            mets.append(m)
        out[mode] = {
            "time_s": t, "cpu_s": cpu, "time_per_pair_s": t / n_pairs,
            "cpu_per_pair_s": cpu / n_pairs, "iors": [r.ior for r in res],
            "depth_rmse_rel_max": max(m["depth_rmse_rel"] for m in mets),
            "aad_pca_deg_max": max(m["aad_pca_deg"] for m in mets),
            "ior_error_max": max(m["ior_error"] for m in mets),
            "per_pair": [
                {k: m[k] for k in ("depth_rmse_rel", "aad_pca_deg", "ior_error")} for m in mets
            ],
            "peak_rss_gb_after": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
        }  # fmt: skip
        if mode == "workers":
            out[mode].update(workers=int(workers), worker_peak_rss_gb=kids()[1])
        print(f"batch {mode}: {json.dumps(out[mode])}", flush=True)
    last = out[next(m for m in ("packed", "workers", "sequential") if m in out)]
    out["time_per_pair_s"] = last["time_per_pair_s"]
    out["peak_rss_gb"] = last["peak_rss_gb_after"]
    return out


def thread_check(shape_name: str, size: int, cfg: PNCConfig, threads: int, evals: int = 8) -> list:
    """Per level of ``cfg``'s schedule (exact input, float32, the answer-free start, index
    1.45): whether the energy and its gradient are the same bits on one thread and on
    ``threads``, the CPU and wall time per evaluation (forward and backward, ``evals`` x
    stride^2 evaluations, the counts alternated three times), and on the coarsest level one
    converged L-BFGS solve (``_lbfgs_solve``, ``cfg``'s stop) from the same start on each
    count."""
    from torchrecon.surface import pnc
    from torchrecon.surface.pnc import PNCLevel

    views = [v.to(dtype=torch.float32) for v in _input_views(shape_name, "exact", size, 0)]
    c = cfg.replace(denoise_window=0)
    views = pnc._prepare_views(views, c)
    D_start, radius = pnc._start_depths(views, c, None)
    counts, rows = (1, int(threads)), []
    for stride in c.strides:
        corr = pnc._level_views(views, stride)
        lv = PNCLevel.build(corr, D_start.median(), c.pca_min_valid, None)
        D0 = torch.stack(
            [pnc._resample_depth(D_start[k], views[k].camera, corr[k].camera) for k in (0, 1)]
        )
        n_ev = max(1, evals * int(stride) ** 2 // 4)
        got, cost = {}, {n: [0.0, 0.0] for n in counts}
        for _rep in range(3):
            for n in counts:
                torch.set_num_threads(n)
                c0, w0 = time.process_time(), time.perf_counter()
                for _ in range(n_ev):
                    D = D0.clone().requires_grad_(True)
                    lv.reset_cache()
                    lv.unfreeze()
                    E, _ = pnc.config_energy(D, torch.tensor(1.45), lv, c)
                    (g,) = torch.autograd.grad(E, D)
                cost[n][0] += time.process_time() - c0
                cost[n][1] += time.perf_counter() - w0
                got[n] = (E.detach(), g)
        row = {
            "stride": int(stride), "grid": list(D0.shape[-2:]),
            "energy_same_bits": bool(torch.equal(got[1][0], got[counts[1]][0])),
            "gradient_same_bits": bool(torch.equal(got[1][1], got[counts[1]][1])),
            "ms_cpu_per_eval": {n: 1e3 * cost[n][0] / (3 * n_ev) for n in counts},
            "ms_wall_per_eval": {n: 1e3 * cost[n][1] / (3 * n_ev) for n in counts},
        }  # fmt: skip
        if stride == c.strides[0]:
            sol = {}
            for n in counts:
                torch.set_num_threads(n)
                sol[n] = pnc._lbfgs_solve(
                    D0.clone(), 1.45, radius, lv, c, int(c.converged_steps),
                    float(c.converged_tol), int(c.converged_patience),
                )  # fmt: skip
            a, b = sol[1], sol[counts[1]]
            row["lbfgs"] = {
                "energy": {n: sol[n][0] for n in counts},
                "dE_dn": {n: sol[n][2] for n in counts},
                "depth_max_diff_mm": float((a[1] - b[1]).abs().max()) * 1e3,
            }
        rows.append(row)
        print(f"threads-check: {json.dumps(row)}", flush=True)
    a, b = torch.randn(2, 8192, generator=torch.Generator().manual_seed(0))
    dots = {}
    for n in counts:
        torch.set_num_threads(n)
        dots[n] = float(a.dot(b))
    print(
        f"threads-check: torch.dot of 8192 floats, {dots} (same bits: {len(set(dots.values())) == 1})"
    )
    return rows


def _e2e_scene(size: int, n_images: int = 320):
    """The virtual lab's two-monitor-position sphere scene at ``size`` px and its matting plan."""
    from torchrecon.matting.plan import make_plan
    from torchrecon.sim import load_scene

    root = Path(__file__).resolve().parents[1]
    scene = load_scene(
        root / "configs/scenes/sphere_2pos.yaml",
        {
            "rig": {
                "camera": {"width": size, "height": size, "fov_x": 0.25},
                "turntable": {"axis_point": [0, 0, 0.1], "axis_dir": [0, 0, 1], "angles": [0.0, math.pi]},
            }
        },
    )  # fmt: skip
    mon = scene.rig.monitor
    plan = make_plan(mon.n_rows, mon.n_cols, n_images, regions=4, seed=7)
    return scene, plan


def run_e2e(size: int, cfg: PNCConfig, seed: int, out: Path, n_images: int = 320) -> dict:
    """Virtual lab -> rendered frames (320 images per capture, camera noise 0.005) -> mattes
    (compressive-sensing solver of the matting stage) -> screen points -> correspondences."""
    from torchrecon.surface.matted_views import matted_views

    scene, plan = _e2e_scene(size, n_images)
    t0 = time.perf_counter()
    mv = matted_views(scene, plan, seed)
    views, gts, t_matte = mv.views, mv.ground_truth, mv.matte_seconds
    t_prep = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = reconstruct(views, cfg)
    t_rec = time.perf_counter() - t0
    met = surface_metrics(
        res.depth, res.pca_normals, res.snell_normals, res.valid,
        torch.stack([g["depth"] for g in gts]), torch.stack([g["normal"] for g in gts]),
        torch.stack([g["valid"] for g in gts]), res.ior, 1.5, 0.1,
    )  # fmt: skip
    met.update(
        shape="sphere(virtual lab)", input="e2e", size=size, diameter_m=0.1, ior=res.ior,
        time_s=t_rec, prep_s=t_prep, matte_s=t_matte, n_images=n_images, energy=res.energy,
        counts=res.counts, back_point_rmse_rel=math.nan,
        coverage=min((c for c in res.coverage() if c is not None), default=math.nan),
        init_scale=next((h["init_scale"] for h in res.history if "init_scale" in h), None),
        denoise_window=_window_used(cfg, res), denoise_noise_um=_noise_used(res),
    )  # fmt: skip
    return met


RAY_BINS = ((0, 1), (2, 3), (4, 6), (7, 11), (12, 10**6))


def ray_errors(shape_name: str, size: int, windows: list[int], seed: int) -> list[dict]:
    """How far the denoised incident rays of the noisy front view (0.5 monitor px) are from
    the exact ones, by the pixel's distance to the valid region's edge (``inner_radius``: 0 on
    the edge) and window (0: not denoised): RMS direction error (arcmin) and point error (mm)."""
    from torchrecon.surface.denoise import inner_radius

    rig = SyntheticRig(width=size, height=size)
    g = trace_view(SHAPES[shape_name](), rig, 1.5, 0.0)
    exact = view_correspondences(g, rig).to(dtype=torch.float32)
    gen = torch.Generator().manual_seed(seed)
    noisy = view_correspondences(g, rig, noise_px=0.5, generator=gen).to(dtype=torch.float32)
    m = exact.valid & noisy.valid
    r = inner_radius(m, RAY_BINS[-1][0])
    rows = []
    for w in windows:
        v = noisy.smoothed(w) if w > 1 else noisy
        cos = (v.in_dir * exact.in_dir).sum(-1).clamp(-1.0, 1.0)
        e_dir = torch.rad2deg(torch.acos(cos)) * 60.0
        e_pt = (v.in_point - exact.in_point).norm(dim=-1) * 1e3
        for a, b in RAY_BINS:
            sel = m & (r >= a) & (r <= b)
            rows.append({
                "shape": shape_name, "size": size, "window": w, "edge_px": [a, b],
                "pixels": int(sel.sum()), "dir_rms_arcmin": float(e_dir[sel].pow(2).mean().sqrt()),
                "point_rms_mm": float(e_pt[sel].pow(2).mean().sqrt()),
            })  # fmt: skip
    return rows


def fine_profile(
    shape_name: str, kind: str, size: int, cfg: PNCConfig, seed: int, iors: list[float],
    steps: int, tol: float, truth: bool = False, exact_window: int = 0,
) -> list[dict]:  # fmt: skip
    """The solved energy over the index on each grid of ``cfg``'s schedule: the schedule's
    first level run as ``reconstruct`` runs it (thickness start, coarse search, its Adam and
    its IOR refinement: the coarsest grid's solution), then on every grid the depths solved
    at each of ``iors`` (one packed L-BFGS problem, every point from that solution resampled,
    at most ``steps`` steps, the converged stop at ``tol``), their energies, slopes ``dE/dn``
    and the least-squares parabola's vertex. ``truth``: every point from the true depths
    instead (the first level skipped) and the energy at the true depths too. Exact input
    denoised with ``exact_window`` (0: not denoised, as the rows)."""
    from torchrecon.surface import pnc
    from torchrecon.surface.packed import lbfgs_solve_levels, thickness_start
    from torchrecon.surface.pnc import PNCLevel

    if kind == "exact":
        cfg = cfg.replace(denoise_window=int(exact_window))
    c0 = time.process_time()
    views = pnc._prepare_views(_input_views(shape_name, kind, size, seed), cfg)
    D_start, radius = pnc._start_depths(views, cfg, None)
    z_ref = D_start.median()
    corr = pnc._level_views(views, cfg.strides[0])
    lv = PNCLevel.build(corr, z_ref, cfg.pca_min_valid, None)
    cam0 = [c.camera for c in corr]
    D0 = torch.stack([pnc._resample_depth(D_start[k], views[k].camera, cam0[k]) for k in (0, 1)])
    rows: list[dict] = []
    if truth:
        rig = SyntheticRig(width=size, height=size)
        gts = [trace_view(SHAPES[shape_name](), rig, 1.5, a) for a in (0.0, math.pi)]
        Dt = torch.stack([g.depth for g in gts]).to(D_start)
        Dt = torch.where(Dt > 0, Dt, D_start)
    else:
        # as reconstruct does (the calibration check's evaluation warm-starts the casts)
        raw = pnc._raw(cfg.ior_init, D_start)
        pnc._check_calibration(D0, 1.0 + torch.exp(raw), lv)
        n0 = float(1.0 + torch.exp(raw))
        pnc.set_robust_scale(lv, D0, n0, cfg)
        D0, _, _ = thickness_start(D0, pnc._pivot_depths(views), n0, radius, lv, cfg)
        hist: list[dict] = []
        D0, raw = pnc._solve_level(0, D0, raw, radius, lv, cfg, hist, None)
        rows.append({"grid": "first level", "ior": float(1.0 + torch.exp(raw)),
                     "cpu_s": time.process_time() - c0})  # fmt: skip
    for stride in cfg.strides:
        c1 = time.process_time()
        corr = pnc._level_views(views, stride)
        lvl = PNCLevel.build(corr, z_ref, cfg.pca_min_valid, None)
        if truth:
            Dw = Dt[:, ::stride, ::stride].contiguous()
        else:
            Dw = torch.stack([pnc._resample_depth(D0[k], cam0[k], corr[k].camera) for k in (0, 1)])
        row: dict = {"grid": f"{corr[0].shape[0]} x {corr[0].shape[1]}", "iors": list(iors)}
        if truth:
            with torch.no_grad():
                lvl.unfreeze()
                lvl.reset_cache()
                row["E_true_depths"] = [
                    float(pnc.config_energy(Dw, torch.tensor(n).to(Dw), lvl, cfg)[0]) for n in iors
                ]
        res = lbfgs_solve_levels([(Dw, n, radius, lvl) for n in iors], cfg, steps, tol, 3)
        es = [r[0] for r in res]
        n_star, ok = pnc.profile_vertex(iors, es, min(iors), max(iors))
        row.update(E=es, dEdn=[r[2] for r in res], vertex=n_star if ok else None,
                   cpu_s=time.process_time() - c1)  # fmt: skip
        rows.append(row)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--shapes", nargs="+", default=["sphere", "ellipsoid", "blob"])
    ap.add_argument("--inputs", nargs="*", default=["exact", "noisy", "e2e"])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="bench_out/surface")
    ap.add_argument("--quick", action="store_true", help="96 x 96, sphere, exact and noisy")
    ap.add_argument("--e2e-images", type=int, default=320, help="images per matte capture")
    ap.add_argument("--stop-tol", type=float, default=0.0, help="PNCConfig.stop_tol (0: off)")
    ap.add_argument("--stop-patience", type=int, default=10, help="PNCConfig.stop_patience")
    ap.add_argument(
        "--refine-method", choices=["profile", "secant", "joint", "converged"], default=None,
        help="PNCConfig.refine_method (default: the config's)",
    )  # fmt: skip
    ap.add_argument("--secant-steps", type=int, default=None, help="PNCConfig.secant_steps")
    ap.add_argument(
        "--refine-levels", type=int, nargs="*", default=None,
        help="PNCConfig.refine_levels (negative: from the finest; none given: off)",
    )  # fmt: skip
    ap.add_argument(
        "--profile", action="store_true",
        help="CPU time of each phase of the schedule (cProfile, CPU clock; inflates small ops)",
    )  # fmt: skip
    ap.add_argument(
        "--config", default=None,
        help="a YAML file of PNCConfig fields (e.g. configs/surface/fast.yaml) under --set",
    )  # fmt: skip
    ap.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="a PNCConfig field, e.g. --set search_optimizer=lbfgs (repeatable)",
    )  # fmt: skip
    ap.add_argument(
        "--batch",
        type=int,
        default=0,
        help="also time reconstruct_pairs on this many pairs (the first shape, exact input), "
        "one after the other and packed",
    )
    ap.add_argument(
        "--batch-modes", nargs="+", choices=["sequential", "packed", "workers"],
        default=["sequential", "packed"],
        help="with --batch: which modes to run (workers: PNCConfig.pair_workers = --workers)",
    )  # fmt: skip
    ap.add_argument(
        "--workers", type=int, default=2,
        help="with --batch-modes workers: the one-thread processes the pairs are split over",
    )  # fmt: skip
    ap.add_argument(
        "--shared-ior", action="store_true",
        help="with --batch: one index for all pairs (packed only)",
    )  # fmt: skip
    ap.add_argument(
        "--ray-errors", type=int, nargs="+", default=None, metavar="W",
        help="only print the noisy front view's denoised-ray errors against the exact rays by "
        "distance to the valid region's edge, for these windows (0: raw), and exit",
    )  # fmt: skip
    ap.add_argument(
        "--eval-cost", nargs="*", default=None, metavar="FIELD",
        help="only print the packed energy's ops and CPU per evaluation with its gradient on "
        "each level (each shape, exact input, one problem), for the config and with each "
        "boolean PNCConfig FIELD given on (e.g. affine_cast), alternated in one process",
    )  # fmt: skip
    ap.add_argument("--eval-reps", type=int, default=12, help="--eval-cost: pairs timed")
    ap.add_argument(
        "--threads-check", action="store_true",
        help="only print, per level of the first shape (exact input), whether the energy and "
        "its gradient are the same bits on one thread and on --threads, the time per "
        "evaluation on each, and one converged L-BFGS solve on each, and exit",
    )  # fmt: skip
    ap.add_argument(
        "--noise", action="store_true",
        help="only print each input's measured screen-point noise (the 7 x 7 fit's median "
        "residual, mm, per view) and the windows 'auto' picks (size alone; size and noise), "
        "and exit",
    )  # fmt: skip
    ap.add_argument(
        "--fine-profile", type=float, nargs="+", default=None, metavar="N",
        help="only print, for each shape and input, the solved energy at these indices on "
        "every grid of the schedule (each point from the first level's solution, one packed "
        "L-BFGS problem per grid), its slopes and vertex, and exit",
    )  # fmt: skip
    ap.add_argument("--fine-steps", type=int, default=200, help="--fine-profile: step limit")
    ap.add_argument("--fine-tol", type=float, default=1e-3, help="--fine-profile: stop tol")
    ap.add_argument(
        "--fine-truth", action="store_true",
        help="--fine-profile: every point from the true depths (and their energy printed)",
    )  # fmt: skip
    ap.add_argument(
        "--fine-exact-window", type=int, default=0,
        help="--fine-profile: denoise exact input with this window (0: not, as the rows)",
    )  # fmt: skip
    args = ap.parse_args(argv)
    if args.ray_errors:
        torch.set_num_threads(args.threads)
        bins = " ".join(f"{f'{a}-{b}' if b < 10**6 else f'{a}+':>15}" for a, b in RAY_BINS)
        print(f"{'shape/size':<14} {'window':>6}  edge px: {bins}  (arcmin / mm)")
        for shape in args.shapes:
            rows = ray_errors(shape, args.size, args.ray_errors, args.seed)
            for w in args.ray_errors:
                cells = " ".join(
                    f"{x['dir_rms_arcmin']:6.2f} / {x['point_rms_mm']:5.3f}"
                    for x in rows if x["window"] == w
                )  # fmt: skip
                print(f"{shape + '/' + str(args.size):<14} {w:>6}           {cells}")
        return 0
    if args.quick:
        args.size, args.shapes, args.inputs = 96, ["sphere"], ["exact", "noisy"]
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = PNCConfig(stop_tol=args.stop_tol, stop_patience=args.stop_patience)
    if args.config:
        cfg = PNCConfig.from_dict(
            deep_merge(cfg.to_dict(), load_yaml_mapping(args.config, "PNC config")), args.config
        )
    extra = {
        "refine_method": args.refine_method,
        "secant_steps": args.secant_steps,
        "refine_levels": None if args.refine_levels is None else tuple(args.refine_levels),
    }
    cfg = cfg.replace(**{k: v for k, v in extra.items() if v is not None})
    if args.overrides:
        over = parse_overrides(args.overrides)
        PNCConfig.check_overrides(over)
        cfg = PNCConfig.from_dict(deep_merge(cfg.to_dict(), over), "bench_surface --set")
    if args.eval_cost is not None:
        rows = [r for shape in args.shapes for r in evaluation_cost(
            shape, args.size, cfg, args.eval_reps, args.eval_cost)]  # fmt: skip
        print(f"{'figure':<48} {'value':>12}  target")
        for r in rows:
            name = f"{r['grid'][0]} px {r['variant']}"
            print(f"{name + ' ops per evaluation':<48} {r['ops']:>12d}  -")
            print(f"{name + ' cpu_ms per evaluation':<48} {r['cpu_ms']:>12.2f}  -")
            if r["variant"] != "config":
                print(f"{name + ' energy rel. change':<48} {r['energy_rel_change']:>12.2g}  -")
        atomic_write_json(
            out / "bench_surface_eval_cost.json",
            {"size": args.size, "threads": args.threads, "load_average": os.getloadavg(),
             "torch": torch.__version__, "config": cfg.to_dict(), "rows": rows},
        )  # fmt: skip
        return 0
    if args.threads_check:
        thread_check(args.shapes[0], args.size, cfg, args.threads)
        return 0
    if args.fine_profile:
        torch.set_num_threads(args.threads)
        for shape in args.shapes:
            for kind in args.inputs:
                rows = fine_profile(
                    shape, kind, args.size, cfg, args.seed, args.fine_profile, args.fine_steps,
                    args.fine_tol, args.fine_truth, args.fine_exact_window,
                )  # fmt: skip
                for r in rows:
                    print(f"{shape}/{kind}: {json.dumps(r)}", flush=True)
        return 0
    if args.noise:
        print(f"{'shape/input/size':<24} {'noise mm (front, back)':>24}  window: size / size+noise")
        for shape in args.shapes:
            for kind in args.inputs:
                if kind == "e2e" and shape != "sphere":
                    continue
                r = measure_noise(shape, kind, args.size, cfg, args.seed)
                nm = ", ".join(f"{x:.3f}" for x in r["noise_mm"])
                print(
                    f"{f'{shape}/{kind}/{args.size}':<24} {nm:>24}  "
                    f"{r['window_size_rule']:>6} / {r['window_size_and_noise']}",
                    flush=True,
                )
        return 0
    rows, results, skipped = [], [], []
    for shape in args.shapes:
        for kind in args.inputs:
            if kind == "e2e":
                if shape != "sphere":
                    skipped.append(
                        f"{shape}/e2e: the virtual lab scene with two monitor positions is the sphere"
                    )
                    continue
                r = run_e2e(args.size, cfg, args.seed, out, args.e2e_images)
            else:
                r = run_case(shape, kind, args.size, cfg, args.seed, out, args.profile)
            results.append(r)
            tg = TARGETS[kind]
            for key in ("depth_rmse_rel", "aad_pca_deg", "aad_snell_deg", "ior_error"):
                rows.append((f"{shape}/{kind} {key}", r[key], f"<= {tg[key]}"))
            rows.append((f"{shape}/{kind} back_point_rmse_rel", r["back_point_rmse_rel"], "-"))
            rows.append((f"{shape}/{kind} coverage (worse view)", r["coverage"], "-"))
            rows.append((f"{shape}/{kind} time_s", r["time_s"], f"<= {TIME_TARGET_S}"))
            if r.get("denoise_window") is not None:
                rows.append((f"{shape}/{kind} denoise window (px)", r["denoise_window"], "-"))
            if r.get("denoise_noise_um") is not None:
                rows.append((f"{shape}/{kind} denoise noise (um)", r["denoise_noise_um"], "-"))
            if r.get("init_scale") is not None:
                rows.append((f"{shape}/{kind} init_scale (thickness start)", r["init_scale"], "-"))
            if "cpu_s" in r:
                rows.append((f"{shape}/{kind} cpu_s (all threads)", r["cpu_s"], "-"))
            for ph, sec in (r.get("phases_cpu_s") or {}).items():
                rows.append((f"{shape}/{kind} cpu_s {ph} (profiled)", sec, "-"))
            print(
                f"done {shape}/{kind}: {json.dumps({k: r[k] for k in ('depth_rmse_rel', 'aad_pca_deg', 'aad_snell_deg', 'ior', 'time_s')})}",
                flush=True,
            )
    batch = None
    if args.batch > 0:
        batch = run_batch(
            args.shapes[0],
            args.size,
            cfg,
            args.batch,
            args.shared_ior,
            tuple(args.batch_modes),
            args.workers,
        )
        for mode in ("sequential", "packed", "workers"):
            if mode not in batch:
                continue
            b = batch[mode]
            name = f"batch of {args.batch}, {mode}"
            rows.append((f"{name} cpu_per_pair_s", b["cpu_per_pair_s"], "-"))
            rows.append((f"{name} time_per_pair_s", b["time_per_pair_s"], "-"))
            rows.append((f"{name} peak_rss_gb (after)", b["peak_rss_gb_after"], "-"))
            rows.append((f"{name} worst depth_rmse_rel", b["depth_rmse_rel_max"], "-"))
            rows.append((f"{name} worst ior_error", b["ior_error_max"], "-"))
    print(f"\n{'figure':<42} {'value':>12}  target")
    for name, val, tgt in rows:
        print(f"{name:<42} {val:>12.5g}  {tgt}")
    for s in skipped:
        print(f"not run: {s}")
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    atomic_write_json(
        out / "bench_surface.json",
        {
            "size": args.size,
            "threads": args.threads,
            "load_average": load,
            "machine": platform.processor() or platform.machine(),
            "python": sys.version.split()[0],
            "torch": torch.__version__,
            "config": {
                k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.__dict__.items()
            },
            "targets": TARGETS,
            "results": results,
            "batch": batch,
            "not_run": skipped,
        },
    )
    print(f"wrote {out / 'bench_surface.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
