"""Environment-matting benchmark on the virtual lab: accuracy and extraction time vs images.

Scenes: the rim-filling glass sphere and bumpy blob (``sphere_rim``, ``blob_rim``: the
monitor fills the camera's whole view behind the object, rim included) and the held-out
rim-filling ellipsoid (``ellipsoid_rim``: no setting was chosen on it), traced with dense,
adaptively supersampled pixel footprints (``Scene.trace_footprints``: refined while
neighbouring samples land more than ``--gap`` monitor pixels apart, up to
``--max-supersample`` per side), and, as extra rows, today's sphere and blob with their fixed
4 samples per pixel. For each at camera 640x480, monitor 1024x1024, camera noise sigma 0.005
(of white), 8-bit gamma-pre-compensated monitor images:

- compressive captures with phase (k = 4 regions) at 100, 160, 200, 320, 400, 800 images,
  without phase (k = 1) at 100, 160 and 320 images (the second scene: 160 and 320), and the
  full-sampling DFT baseline (every frame of both periods);
- each solved with the greedy group-sparse solver (``cs``; the DFT baseline with ``dft``);
- composited over a procedural natural-looking background the solver never saw, compared with
  the virtual lab's own noiseless render of that background (PSNR inside the object and over
  the whole image; for every scene also inside 0.8 of the object's radius and the outer ring
  beyond it, the radius being that of the silhouette's equivalent disc about its centroid),
  screen-point error against the ground-truth transport, W support recovery (fixed-sample
  scenes), and the footprint statistics: monitor lines per pixel-channel per axis in the
  object (median, 90th percentile, max).

``--convergence 2 4 8 16`` adds, for the first scene, the 320-image composite PSNR for each
max supersample side (does the matte error stop changing with more samples?); ``--matting
KEY=VALUE`` passes MattingConfig settings to every solve (e.g. ``max_width=64 slots=8``).

Frames are rendered and solved in bands of camera rows so memory stays bounded; the timed
figure (extraction of the 320-image capture) is also measured as one full-image in-memory solve
and, unless ``--no-cli``, end to end through ``torchrecon matte`` on a capture written to disk
(wall time and peak memory of that process). Prints a table (figure, value, target), writes
JSON and two PNG plots (accuracy vs images, time vs images) to ``--out``.

    python tools/bench_matting.py            # full run (about 15 min on 2 free cores)
    python tools/bench_matting.py --quick    # a small run (320x240 camera, fewer points)
    python tools/bench_matting.py --timing-only --scenes sphere_rim   # the 640x480 timing alone
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from torchrecon.eval.image import natural_background
from torchrecon.eval.matting import composite_psnr, screen_point_error, support_recovery
from torchrecon.fileio import atomic_write_json
from torchrecon.matting.config import MattingConfig
from torchrecon.matting.matte import Matte, extract_matte_from_frames
from torchrecon.matting.plan import make_plan, render_plan_frames
from torchrecon.sim import load_scene

ROOT = Path(__file__).resolve().parents[1]
SCENES = {
    "sphere_rim": "configs/scenes/sphere_rim.yaml",
    "blob_rim": "configs/scenes/blob_rim.yaml",
    # held out: a tilted, off-axis fused-silica ellipsoid; no setting was chosen on it
    "ellipsoid_rim": "configs/scenes/ellipsoid_rim.yaml",
    "sphere": "configs/scenes/sphere_640.yaml",
    "blob": "configs/scenes/blob.yaml",
}
# the rim-filling scenes are traced densely (adaptive supersampling: Scene.trace_footprints);
# today's scenes keep their fixed 4 samples per pixel (extra rows, comparable with earlier runs)
DENSE = ("sphere_rim", "blob_rim", "ellipsoid_rim")
RING = 0.8  # the outer ring: object pixels beyond this fraction of the object's radius
NOISE = 0.005
BRIGHTNESS = 0.9  # exposure: the monitor's white reads 0.9, leaving headroom for noise


def scene_at(name: str, width: int, height: int, n_mon: int):
    over = {
        "rig": {
            "camera": {"width": width, "height": height},
            "monitor": {"n_rows": n_mon, "n_cols": n_mon, "brightness": BRIGHTNESS},
            "monitor_positions": [0.0],
            "turntable": None,
        }
    }
    return load_scene(ROOT / SCENES[name], over)


def trace_scene(sc, name: str, max_ss: int, gap: float):
    """Dense footprints for the rim-filling scenes, the fixed-sample trace for the others."""
    if name in DENSE:
        return sc.trace_footprints(max_supersample=max_ss, gap=gap)
    return sc.trace()


def radial(object_mask: torch.Tensor) -> torch.Tensor:
    """``(H, W)`` distance of each pixel from the silhouette's centroid in units of the
    silhouette's equivalent radius ``sqrt(area / pi)`` (1 at the rim of a round object)."""
    obj = object_mask > 0
    h, w = obj.shape
    yy, xx = torch.meshgrid(
        torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij"
    )
    n = obj.sum().clamp_min(1)
    cy, cx = yy[obj].sum() / n, xx[obj].sum() / n
    r_eq = (n / torch.pi).sqrt()
    return (((yy - cy) ** 2 + (xx - cx) ** 2).sqrt() / r_eq).float()


def footprint_stats(tr) -> dict:
    """Monitor lines per pixel-channel per axis in the object (lit pixel-channels): median,
    90th percentile, max; for a fixed-sample trace, the distinct lines among its samples."""
    obj = (tr.object_mask > 0)[..., None].expand(*tr.object_mask.shape, 3) & (tr.rho() > 0.03)
    out = {}
    for axis in ("row", "col"):
        if hasattr(tr, "footprint_lines"):
            n = tr.footprint_lines(axis)
        else:
            idx, wt = tr.line_transport(axis)
            idx = torch.where(wt > 0, idx, torch.full_like(idx, -1)).sort(-1).values
            n = ((idx[..., 1:] != idx[..., :-1]) & (idx[..., 1:] >= 0)).sum(-1) + (
                idx[..., :1] >= 0
            ).sum(-1)
        v = n[obj].double()
        out[axis] = {
            "median": float(v.median()) if v.numel() else 0.0,
            "p90": float(v.quantile(0.9)) if v.numel() else 0.0,
            "max": float(v.max()) if v.numel() else 0.0,
        }
    return out


MATTING: dict = {}  # MattingConfig settings of every solve (--matting)


def _typed(kw: dict) -> dict:
    """``--matting`` strings converted to the types of the MattingConfig defaults."""
    base = MattingConfig()
    out = {}
    for k, v in kw.items():
        if not hasattr(base, k):
            raise SystemExit(f"--matting: unknown MattingConfig setting {k!r}")
        d = getattr(base, k)
        if isinstance(d, bool):
            out[k] = str(v).lower() in ("1", "true", "yes")
        elif isinstance(d, (int, float)):
            out[k] = type(d)(v)
        else:
            out[k] = v
    return out


def band_radial(rad: torch.Tensor, step: int) -> torch.Tensor:
    return rad[::step]


def convergence(sc, name, sides, gap, bg, row_step, height, n_mon, args) -> list:
    """Composite PSNR (320 images, phase) for each max supersample side: the matte error should
    stop changing once the footprints are integrated densely enough."""
    out = []
    plan = make_plan(n_mon, n_mon, 320, regions=4, seed=7)
    for side in sides:
        t0 = time.perf_counter()
        trf = trace_scene(sc, name, side, gap) if name in DENSE else sc.trace()
        t_tr = time.perf_counter() - t0
        tr = band(trf, 0, height, row_step)
        rad = band_radial(radial(trf.object_mask), row_step)
        ref = tr.render(bg)
        m, _ = solve_config(tr, plan, "cs", 50, args.budget_gb * 1e9)
        r = evaluate(m, tr, bg, ref, None, rad)
        row = {"max_supersample": side, "trace_s": t_tr, "psnr_object": r["psnr_object"],
               "psnr_inner": r["psnr_inner"], "psnr_outer_ring": r["psnr_outer_ring"],
               "lines_row_p90": footprint_stats(trf)["row"]["p90"]}  # fmt: skip
        out.append(row)
        print(f"[{name}] convergence: {row}", flush=True)
    return out


def separable_render(fp, bg: torch.Tensor, chunk: int = 2048) -> torch.Tensor:
    """The photograph of ``bg`` (display values) through the EXACT row and column marginals of
    every pixel-channel of a dense trace, ``F + rho sum_rc W_row(r) W_col(c) B(r, c)``, with no
    noise and no solver: the ceiling of any separable matte of that view. ``(H, W, C)``."""
    mon = fp.monitor
    nr, nc = mon.n_rows, mon.n_cols
    light = mon.emitted(bg).double()  # (nr, nc, C), brightness included like the weights
    h, w, c = fp.background.shape
    cnt = fp.counts()
    out = torch.zeros(h * w * c, dtype=torch.float64)
    for a in range(0, h * w * c, chunk):
        pcs = torch.arange(a, min(a + chunk, h * w * c))
        k = cnt[pcs]
        if int(k.sum()) == 0:
            continue
        local = torch.repeat_interleave(torch.arange(pcs.numel()), k)
        starts = fp.offsets[pcs]
        first = torch.cumsum(k, 0) - k
        take = torch.repeat_interleave(starts - first, k) + torch.arange(int(k.sum()))
        px, wt = fp.pixel[take], fp.weight[take].double()
        wr = torch.zeros(pcs.numel(), nr, dtype=torch.float64)
        wc = torch.zeros(pcs.numel(), nc, dtype=torch.float64)
        wr.index_put_((local, px // nc), wt, accumulate=True)
        wc.index_put_((local, px % nc), wt, accumulate=True)
        rho = wr.sum(-1).clamp_min(1e-30)
        ch = pcs % c
        for cc in range(c):
            sel = ch == cc
            if bool(sel.any()):
                v = ((wr[sel] @ light[..., cc]) * wc[sel]).sum(-1) / rho[sel]
                out[pcs[sel]] = v
    img = out.reshape(h, w, c).float() + fp.background + fp.ambient
    return img.clamp(0, 1)


def band(trace, a: int, b: int, step: int = 1):
    """The trace of camera rows a..b (every ``step``-th; every per-pixel field sliced)."""
    if hasattr(trace, "crop_rows"):
        return trace.crop_rows(a, b, step)
    h = trace.weight.shape[0]
    kw = {}
    for f in dataclasses.fields(trace):
        v = getattr(trace, f.name)
        if isinstance(v, torch.Tensor) and v.dim() >= 2 and v.shape[0] == h:
            kw[f.name] = v[a:b:step]
    return dataclasses.replace(trace, **kw)


def render_frames(tr, plan, gen):
    return render_plan_frames(tr, plan, NOISE, gen)


def solve_config(tr, plan, solver: str, seed: int, budget_bytes: float, **kw):
    """Render + solve in bands; returns the matte and the summed solve time."""
    h, w, c = tr.height, tr.width, tr.channels
    per_row = plan.n_images * w * c * 4
    rows_per_band = max(8, min(h, int(budget_bytes // per_row)))
    parts, t_solve = [], 0.0
    for bi, a in enumerate(range(0, h, rows_per_band)):
        b = min(h, a + rows_per_band)
        gen = torch.Generator().manual_seed(seed * 1000 + bi)
        black, white, rows, cols = render_frames(band(tr, a, b), plan, gen)
        t0 = time.perf_counter()
        parts.append(
            extract_matte_from_frames(
                black,
                white,
                rows,
                cols,
                plan,
                MattingConfig(**dict(MATTING, solver=solver, **kw)),
                gamma=tr.monitor.gamma,
            )  # fmt: skip
        )
        t_solve += time.perf_counter() - t0
        del black, white, rows, cols
    return Matte.cat(parts), t_solve


def evaluate(m: Matte, tr, bg, ref, gt_idx: dict | None, rad: torch.Tensor) -> dict:
    comp = m.composite(bg)
    obj = tr.object_mask > 0
    ps = composite_psnr(comp, ref, obj)
    inner = composite_psnr(comp, ref, obj & (rad <= RING))["object"]
    ring = obj & (rad > RING)
    outer = composite_psnr(comp, ref, ring)["object"] if bool(ring.any()) else float("nan")
    sp_gt = tr.screen_points()
    lit = (tr.rho() > 0.05) & m.valid
    obj3 = obj[..., None].expand_as(lit) & lit
    e_obj = screen_point_error(m.screen_points(), sp_gt, obj3)
    e_all = screen_point_error(m.screen_points(), sp_gt, lit)
    if gt_idx is not None:
        idx, wt = gt_idx["row"]
        sup = support_recovery(m.row_idx, m.row_w, idx, wt, m.n_rows, mask=obj3)
    else:  # dense footprints: no fixed-sample support list (see footprint_stats)
        sup = {"precision": float("nan"), "recall": float("nan"), "l1": float("nan")}
    s = m.summary()
    # where the object's squared error is: the outer ring, the flagged (invalid) pixels, and for
    # a dense trace the pixels whose footprint spans >= 12 lines on some axis
    err = ((comp - ref) ** 2).sum(-1)
    tot = float(err[obj].sum()) or 1.0
    inv = ~m.valid.all(-1)
    shares = {
        "err_share_ring": float(err[ring].sum()) / tot,
        "err_share_flagged": float(err[obj & inv].sum()) / tot,
    }
    if hasattr(tr, "footprint_lines"):
        wide = torch.maximum(tr.footprint_lines("row"), tr.footprint_lines("col")).amax(-1) >= 12
        shares["err_share_wide12"] = float(err[obj & wide].sum()) / tot
        shares["wide12_pixels"] = int((obj & wide).sum())
    shares["spread_refit"] = int(m.meta.get("spread_refit", 0))
    return {
        **shares,
        "psnr_object": ps["object"],
        "psnr_inner": inner,
        "psnr_outer_ring": outer,
        "psnr_all": ps["all"],
        "screen_err_median_object": e_obj["median"],
        "screen_err_p90_object": e_obj["p90"],
        "screen_err_median_all": e_all["median"],
        "support_precision_object": sup["precision"],
        "support_recall_object": sup["recall"],
        "w_l1_object": sup["l1"],
        "invalid_pixels": s["invalid"],
        "dark_pixels": s["dark"],
        "mean_residual": s["mean_residual"],
    }


def cli_run(tr, plan, seed: int, threads: int) -> dict:
    """Write the capture to disk (same layout as 'torchrecon patterns' + a renderer) and time
    'torchrecon matte' in a fresh process: wall time and its peak RSS."""
    from torchrecon.capture.format import CameraCalib, CaptureManifest, FrameRecord, MonitorCalib
    from torchrecon.fileio import write_image

    gen = torch.Generator().manual_seed(seed)
    black, white, rows, cols = render_frames(tr, plan, gen)
    imgs = [black, white] + list(rows) + list(cols)
    with tempfile.TemporaryDirectory(dir=ROOT / "bench_out") as d:
        d = Path(d)
        recs = []
        for i, (pat, img) in enumerate(zip(plan.frames, imgs)):
            rec = FrameRecord(index=i, file=f"frames/{i:04d}.png", pattern=pat)
            write_image(d / rec.file, img, "png16")
            recs.append(rec)
        del imgs, rows, cols
        mon = tr.monitor
        CaptureManifest(
            cameras=[CameraCalib.from_camera(tr.camera, 0, "cam0")],
            frames=recs,
            monitor=MonitorCalib(
                mon.n_rows,
                mon.n_cols,
                float(mon.width_m),
                float(mon.height_m),
                [mon.T_world_monitor.double()],
                float(mon.gamma),
                float(mon.brightness),
            ),  # fmt: skip
            patterns=plan.to_json(),
            source="bench",
        ).save(d)
        env = dict(os.environ, OMP_NUM_THREADS=str(threads))
        cmd = [sys.executable, "-c", _PEAK_WRAPPER, "matte", str(d), "--out", str(d / "m.npz")]
        cmd += ["--threads", str(threads), "--quiet"]
        t0 = time.perf_counter()
        res = subprocess.run(cmd, capture_output=True, text=True, env=env)
        wall = time.perf_counter() - t0
        if res.returncode != 0:
            raise RuntimeError(f"torchrecon matte failed: {res.stderr.strip()}")
        peak_kb = float(res.stderr.strip().splitlines()[-1].split()[-1])
        return {
            "wall_s": wall,
            "peak_rss_gb": peak_kb / 1024**2,
            "summary": res.stdout.strip(),
        }


# 'torchrecon matte' reporting its own peak resident memory (VmHWM of its address space): the
# children's ru_maxrss of this process would count this process's own peak too (the kernel
# carries the parent's high-water mark over the child's exec), i.e. the bench's trace
_PEAK_WRAPPER = """
import re, resource, sys
from torchrecon.cli import main
try:
    rc = main(sys.argv[1:])
finally:
    try:
        with open('/proc/self/status') as f:
            kb = float(re.search(r'VmHWM:\\s+(\\d+)', f.read()).group(1))
    except (OSError, AttributeError):
        kb = float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
    print(f'peak_rss_kb {kb}', file=sys.stderr)
sys.exit(rc)
"""


def timing_only(args, width: int, height: int, n_mon: int, results: dict) -> int:
    """The timed figure alone: trace the first scene, render its 320-image capture, time one
    full-image in-memory extraction (wall, CPU, peak resident memory of this process) and,
    unless ``--no-cli``, ``torchrecon matte`` on it written to disk (a fresh process)."""
    name = args.scenes[0]
    sc = scene_at(name, width, height, n_mon)
    t0 = time.perf_counter()
    tr = trace_scene(sc, name, args.max_supersample, args.gap)
    results["trace_s"] = time.perf_counter() - t0
    plan = make_plan(n_mon, n_mon, 320, regions=4, seed=7)
    black, white, rf, cf = render_frames(tr, plan, torch.Generator().manual_seed(1))
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2
    t0, c0 = time.perf_counter(), time.process_time()
    m = extract_matte_from_frames(
        black, white, rf, cf, plan, MattingConfig(**MATTING), gamma=tr.monitor.gamma
    )
    results["timed_320_in_memory_s"] = time.perf_counter() - t0
    results["timed_320_in_memory_cpu_s"] = time.process_time() - c0
    results["peak_rss_gb_process"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2
    results["peak_rss_gb_before_solve"] = rss0
    results["summary"] = m.summary()
    del black, white, rf, cf, m
    print(
        f"[{name}] {width}x{height}, 320 images, in memory: {results['timed_320_in_memory_s']:.1f} s "
        f"wall, {results['timed_320_in_memory_cpu_s']:.1f} s CPU ({args.threads} threads); peak "
        f"memory of this process {results['peak_rss_gb_process']:.2f} GB (before the solve "
        f"{rss0:.2f} GB: the trace and frames)",
        flush=True,
    )  # fmt: skip
    if not args.no_cli:
        results["timed_320_cli"] = cli_run(tr, plan, 3, args.threads)
        print(f"[{name}] torchrecon matte (disk, fresh process): {results['timed_320_cli']}")
    results["total_s"] = time.perf_counter() - t0
    results["settings"]["host_load_1min_end"] = os.getloadavg()[0]
    atomic_write_json(args.out / "bench_matting_timing.json", results)
    print(
        f"host load average {results['settings']['host_load_1min']:.1f} -> "
        f"{results['settings']['host_load_1min_end']:.1f}; JSON in {args.out}"
    )
    return 0


def plot(results: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    fig2, ax2 = plt.subplots(figsize=(5.5, 4))
    for si, (scene, rows) in enumerate(results["scenes"].items()):
        mk = "os"[si % 2]
        cs = sorted(
            (r for r in rows if r["solver"] == "cs" and r["regions"] > 1), key=lambda r: r["images"]
        )
        x = [r["images"] for r in cs]
        axes[0].plot(x, [r["psnr_object"] for r in cs], f"-{mk}", label=f"{scene}: CS, phase k=4")
        axes[1].plot(
            x, [r["screen_err_median_object"] for r in cs], f"-{mk}", label=f"{scene}: CS, phase"
        )
        ax2.plot(x, [r["solve_s"] for r in cs], f"-{mk}", label=f"{scene}: CS (greedy)")
        nop = sorted(
            (r for r in rows if r["solver"] == "cs" and r["regions"] == 1),
            key=lambda r: r["images"],
        )
        if nop:
            xn = [r["images"] for r in nop]
            axes[0].plot(
                xn, [r["psnr_object"] for r in nop], "--x", ms=8,
                label=f"{scene}: CS, no phase k=1",
            )  # fmt: skip
            axes[1].plot(
                xn, [r["screen_err_median_object"] for r in nop], "--x", ms=8,
                label=f"{scene}: no phase",
            )  # fmt: skip
            ax2.plot(xn, [r["solve_s"] for r in nop], "--x", ms=8, label=f"{scene}: CS, no phase")
        for r in rows:
            if r["solver"] == "dft":
                axes[0].plot(r["images"], r["psnr_object"], "^", ms=8, label=f"{scene}: DFT (full)")
                axes[1].plot(
                    r["images"], r["screen_err_median_object"], "^", ms=8, label=f"{scene}: DFT"
                )
                ax2.plot(r["images"], r["solve_s"], "^", ms=8, label=f"{scene}: DFT (full)")
    axes[0].axhline(36, ls=":", c="k", lw=1)
    axes[0].axhline(33, ls=":", c="grey", lw=1)
    axes[0].set(
        xlabel="images captured", ylabel="composite PSNR in object (dB)", title="accuracy vs images"
    )
    axes[1].axhline(0.5, ls=":", c="k", lw=1)
    axes[1].set(
        xlabel="images captured", ylabel="median screen-point error (monitor px)", yscale="log"
    )
    for a in axes:
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    ax2.set(
        xlabel="images captured",
        ylabel="extraction time (s, 2 threads)",
        title="matte extraction time vs images",
    )
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=7)
    fig.tight_layout()
    fig2.tight_layout()
    for f, name in ((fig, "matting_accuracy.png"), (fig2, "matting_time.png")):
        tmp = out / f".{name}.tmp.png"
        f.savefig(tmp, dpi=110)
        os.replace(tmp, out / name)
    plt.close("all")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--quick", action="store_true", help="small run: 320x240 camera, fewer points")
    ap.add_argument("--out", type=Path, default=ROOT / "bench_out" / "matting")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--scenes", nargs="+", default=list(SCENES), choices=list(SCENES))
    ap.add_argument("--no-cli", action="store_true", help="skip the end-to-end CLI timing")
    ap.add_argument(
        "--no-timed", action="store_true", help="skip the timed full-image 320-image extraction"
    )
    ap.add_argument("--budget-gb", type=float, default=1.0, help="frame memory per band")
    ap.add_argument(
        "--row-step",
        type=int,
        default=None,
        help="evaluate the accuracy sweep on every n-th camera row (default 2 full, 1 quick); "
        "the timed 320-image extraction always uses the whole image",
    )
    ap.add_argument(
        "--max-supersample", type=int, default=16,
        help="dense scenes: the most samples per pixel side of the adaptive trace",
    )  # fmt: skip
    ap.add_argument(
        "--gap", type=float, default=1.0,
        help="dense scenes: refine a pixel while neighbouring samples land more than this many "
        "monitor pixels apart",
    )  # fmt: skip
    ap.add_argument(
        "--images", type=int, nargs="+", default=None,
        help="only these image counts (phase k = 4, cs), instead of the sweep",
    )  # fmt: skip
    ap.add_argument(
        "--matting", nargs="*", default=[], metavar="KEY=VALUE",
        help="MattingConfig settings for every solve (e.g. max_width=1)",
    )  # fmt: skip
    ap.add_argument(
        "--convergence", type=int, nargs="*", default=None, metavar="SIDE",
        help="first scene only: composite PSNR at 320 images for each of these max supersample "
        "sides (is the matte error converged in the samples?)",
    )  # fmt: skip
    ap.add_argument(
        "--camera", type=int, nargs=2, default=None, metavar=("W", "H"),
        help="camera size (default 640 480, --quick 320 240)",
    )  # fmt: skip
    ap.add_argument("--monitor", type=int, default=1024, help="monitor lines per axis")
    ap.add_argument(
        "--timing-only", action="store_true",
        help="only the timed 320-image extraction of the first scene (dense trace, full image, "
        "in memory: wall and CPU time, peak memory; and unless --no-cli through torchrecon "
        "matte); e.g. --timing-only --scenes sphere_rim for the 640x480 target",
    )  # fmt: skip
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    MATTING.update(_typed(dict(kv.partition("=")[::2] for kv in args.matting)))
    args.out.mkdir(parents=True, exist_ok=True)
    (ROOT / "bench_out").mkdir(exist_ok=True)
    width, height = (320, 240) if args.quick else (640, 480)
    if args.camera:
        width, height = args.camera
    row_step = args.row_step or (1 if args.quick else 2)
    n_mon = int(args.monitor)
    configs = (
        [(160, 4, "cs"), (320, 4, "cs"), (320, 1, "cs"), (None, 4, "dft")]
        if args.quick
        else [(100, 4, "cs"), (160, 4, "cs"), (200, 4, "cs"), (320, 4, "cs"), (400, 4, "cs"),
              (800, 4, "cs"), (100, 1, "cs"), (160, 1, "cs"), (320, 1, "cs"), (None, 4, "dft")]
    )  # fmt: skip
    if args.images:
        configs = [(n, 4, "cs") for n in args.images]
    bg = natural_background(n_mon, n_mon, seed=2015)
    results: dict = {
        "settings": {
            "camera": [width, height], "monitor": [n_mon, n_mon], "noise_sigma": NOISE,
            "brightness": BRIGHTNESS, "monitor_bits": 8, "threads": args.threads,
            "quick": bool(args.quick), "host_load_1min": os.getloadavg()[0],
            "sweep_row_step": row_step, "max_supersample": args.max_supersample,
            "gap": args.gap, "matting": dict(MATTING),
        },
        "scenes": {},
    }  # fmt: skip
    t_all = time.perf_counter()
    if args.timing_only:
        return timing_only(args, width, height, n_mon, results)
    for scene_name in args.scenes:
        sc = scene_at(scene_name, width, height, n_mon)
        t_tr = time.perf_counter()
        tr_full = trace_scene(sc, scene_name, args.max_supersample, args.gap)
        t_tr = time.perf_counter() - t_tr
        tr = band(tr_full, 0, height, row_step)
        rad = band_radial(radial(tr_full.object_mask), row_step)
        ref = tr.render(bg)
        gt_idx = None if scene_name in DENSE else {"row": tr.line_transport("row")}
        stats = footprint_stats(tr_full)
        if scene_name in DENSE:
            sep = separable_render(tr, bg)
            obj_b = tr.object_mask > 0
            ceiling = {
                "object": composite_psnr(sep, ref, obj_b)["object"],
                "inner": composite_psnr(sep, ref, obj_b & (rad <= RING))["object"],
                "outer_ring": composite_psnr(sep, ref, obj_b & (rad > RING))["object"],
            }
            results.setdefault("separable_ceiling", {})[scene_name] = ceiling
            print(
                f"[{scene_name}] separable ceiling (exact marginals, no noise): {ceiling}",
                flush=True,
            )
        results.setdefault("footprints", {})[scene_name] = {
            "lines_per_pixel": stats,
            "trace_s": t_tr,
            "samples_mean": float(tr_full.samples.double().mean()) if scene_name in DENSE else 4.0,
        }
        print(
            f"[{scene_name}] traced in {t_tr:.1f} s; monitor lines per pixel in the object, "
            f"row axis median/p90/max {stats['row']['median']:.0f}/{stats['row']['p90']:.0f}/"
            f"{stats['row']['max']:.0f}, col axis {stats['col']['median']:.0f}/"
            f"{stats['col']['p90']:.0f}/{stats['col']['max']:.0f}",
            flush=True,
        )
        if args.convergence and scene_name == args.scenes[0]:
            results["convergence"] = convergence(
                sc, scene_name, args.convergence, args.gap, bg, row_step, height, n_mon, args
            )
        rows = []
        scene_configs = (
            configs
            if scene_name == args.scenes[0] or args.quick
            else [c for c in configs if c[0] in (160, 320, None)]
        )
        for ci, (m_img, k, solver) in enumerate(scene_configs):
            plan = make_plan(n_mon, n_mon, m_img, regions=k, seed=7, full=(solver == "dft"))
            m, t_solve = solve_config(tr, plan, solver, 100 + ci, args.budget_gb * 1e9)
            r = {"images": plan.n_images, "regions": k, "solver": solver, "solve_s": t_solve,
                 "measurement_cost": plan.measurement_cost}  # fmt: skip
            r.update(evaluate(m, tr, bg, ref, gt_idx, rad))
            rows.append(r)
            print(
                f"[{scene_name}] {solver:4s} k={k} images={plan.n_images:5d}: "
                f"PSNR obj {r['psnr_object']:.2f} dB (inside {RING} {r['psnr_inner']:.2f}, "
                f"outer ring {r['psnr_outer_ring']:.2f}), all {r['psnr_all']:.2f} dB, "
                f"screen err median {r['screen_err_median_object']:.3f} px, "
                f"object error in ring {r['err_share_ring']:.2f} / flagged "
                f"{r['err_share_flagged']:.2f}"
                + (f" / >= 12 lines {r['err_share_wide12']:.2f}" if "err_share_wide12" in r else "")
                + f", spread-refit pixel-channels {r['spread_refit']}, "
                f"support P/R {r['support_precision_object']:.3f}/{r['support_recall_object']:.3f}, "
                f"solve {t_solve:.1f} s",
                flush=True,
            )
        if scene_name == args.scenes[0] and not args.no_timed:
            # the timed figure: one full-image in-memory solve of the 320-image capture
            plan = make_plan(n_mon, n_mon, 320, regions=4, seed=7)
            gen = torch.Generator().manual_seed(1)
            black, white, rf, cf = render_frames(tr_full, plan, gen)
            t0 = time.perf_counter()
            extract_matte_from_frames(
                black, white, rf, cf, plan, MattingConfig(**MATTING), gamma=tr.monitor.gamma
            )
            results["timed_320_in_memory_s"] = time.perf_counter() - t0
            del black, white, rf, cf
            print(
                f"[{scene_name}] 320 images, full image in memory: {results['timed_320_in_memory_s']:.1f} s",
                flush=True,
            )
            if not args.no_cli:
                results["timed_320_cli"] = cli_run(tr_full, plan, 3, args.threads)
                print(
                    f"[{scene_name}] torchrecon matte (disk, fresh process): {results['timed_320_cli']}",
                    flush=True,
                )
        results["scenes"][scene_name] = rows
    results["total_s"] = time.perf_counter() - t_all
    results["settings"]["host_load_1min_end"] = os.getloadavg()[0]
    atomic_write_json(args.out / "bench_matting.json", results)
    plot(results, args.out)

    def get(scene, images, k=4, solver="cs"):
        for r in results["scenes"].get(scene, []):
            if (
                r["regions"] == k
                and r["solver"] == solver
                and (images is None or r["images"] == images)
            ):
                return r
        return None

    table = []
    for scene in args.scenes:
        r320, r160 = get(scene, 320), get(scene, 160)
        rdft = get(scene, None, 4, "dft")
        fps = results.get("footprints", {}).get(scene)
        if fps:
            lp = fps["lines_per_pixel"]
            table.append(
                (
                    f"{scene}: monitor lines per pixel in the object, row / col (median, p90, max)",
                    f"{lp['row']['median']:.0f},{lp['row']['p90']:.0f},{lp['row']['max']:.0f} / "
                    f"{lp['col']['median']:.0f},{lp['col']['p90']:.0f},{lp['col']['max']:.0f}",
                    "-",
                )
            )
        dense = scene in DENSE
        for rr, n_img, tg_obj, tg_ring in (
            (r320, 320, ">= 42", ">= 38"),
            (r160, 160, ">= 39", "-"),
        ):
            if rr and dense:
                table.append(
                    (
                        f"{scene}: PSNR object, {n_img} images (dB)",
                        f"{rr['psnr_object']:.2f}",
                        tg_obj,
                    )
                )
                table.append(
                    (
                        f"{scene}: PSNR inside {RING} of the radius, {n_img} (dB)",
                        f"{rr['psnr_inner']:.2f}",
                        "-",
                    )
                )
                table.append(
                    (
                        f"{scene}: PSNR outer ring, {n_img} (dB)",
                        f"{rr['psnr_outer_ring']:.2f}",
                        tg_ring,
                    )
                )
        if dense:
            continue
        if r320:
            table.append(
                (f"{scene}: PSNR object, 320 images (dB)", f"{r320['psnr_object']:.2f}", ">= 36")
            )
            table.append(
                (
                    f"{scene}: median screen-point error, 320 (px)",
                    f"{r320['screen_err_median_object']:.3f}",
                    "<= 0.5",
                )
            )
        if r160:
            table.append(
                (f"{scene}: PSNR object, 160 images (dB)", f"{r160['psnr_object']:.2f}", ">= 33")
            )
        if r320 and rdft:
            table.append(
                (
                    f"{scene}: DFT ({rdft['images']} images) - CS 320 (dB)",
                    f"{rdft['psnr_object'] - r320['psnr_object']:.2f}",
                    "<= 1",
                )
            )
        for n_img in (100, 160, 320):
            rp, rn = get(scene, n_img), get(scene, n_img, 1)
            if rp and rn:
                table.append(
                    (
                        f"{scene}: phase - no phase at {n_img} (dB)",
                        f"{rp['psnr_object'] - rn['psnr_object']:.2f}",
                        "> 0",
                    )
                )
    if "timed_320_in_memory_s" in results:
        table.append(
            (
                "extraction 320 images, in memory (s)",
                f"{results['timed_320_in_memory_s']:.1f}",
                "<= 60",
            )
        )
    if "timed_320_cli" in results:
        c = results["timed_320_cli"]
        table.append(
            ("extraction 320 images, torchrecon matte wall (s)", f"{c['wall_s']:.1f}", "<= 60")
        )
        table.append(("extraction 320 images, peak memory (GB)", f"{c['peak_rss_gb']:.2f}", "<= 4"))
    w0 = max(len(t[0]) for t in table) if table else 10
    print(f"\n{'figure':{w0}s}  {'value':>8s}  target")
    for f, v, tg in table:
        print(f"{f:{w0}s}  {v:>8s}  {tg}")
    print(f"\nhost load average {results['settings']['host_load_1min']:.1f} -> "
          f"{results['settings']['host_load_1min_end']:.1f} (2 cores shared: timings are pessimistic); "
          f"total {results['total_s']:.0f} s; JSON and plots in {args.out}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
