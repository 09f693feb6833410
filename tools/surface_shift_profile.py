"""The PNC energy at the true surfaces and at the true surfaces moved towards the cameras.

A diagnostic of the surface stage's estimator, not of its optimiser: for one analytic shape of
``tools/bench_surface.py`` (the same rig, tracer and noise), it evaluates the coupled two-view
energy (:func:`torchrecon.surface.pnc.config_energy`, the mean PNC residual ``1 - |P . S|``,
segment-weighted where the config's ``segment_weight`` is set)
at the traced depth maps of both views shifted by a common offset ``delta`` (metres; negative:
towards each view's camera, i.e. a thicker object), at the true index. If the energy at
``delta = 0`` is not the lowest of the profile, no schedule can find the truth: the energy's
minimum lies elsewhere.

It prints, per denoising window and per radial band of the silhouette (``r <= 1``: every
pixel; ``0.4``: the central 40 % of the radius), the profile's energies and the offset of its
lowest point, and the quantiles of the residuals at the truth; and writes JSON.

    python tools/surface_shift_profile.py --shape lens --noise 0.5 --windows 0 7 21
    python tools/surface_shift_profile.py --shape lens --noise 0.5 --windows 7 \\
        --set segment_weight=0.5 --offsets -0.08 -0.02 -0.005 -0.002 0 0.002 0.004
    python tools/surface_shift_profile.py --shape sphere --noise 0.5 --windows 7 \\
        --offsets -0.004 -0.002 -0.001 0 0.001 0.002

Every evaluation is one call of the energy without gradient (after one call that warms the
ray casts' starts from the same depths); a 256 px pair takes a few seconds per window.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import torch

from torchrecon.config import deep_merge, load_yaml_mapping, parse_overrides
from torchrecon.fileio import atomic_write_json
from torchrecon.surface.pnc import (
    PNCConfig,
    PNCLevel,
    _prepare_views,
    config_energy,
    initial_depths,
)
from torchrecon.surface.synthetic import SHAPES, SyntheticRig, trace_view, view_correspondences

OFFSETS = (-0.08, -0.04, -0.02, -0.01, -0.005, -0.002, 0.0)
BANDS = (1.0, 0.8, 0.6, 0.4)


def radial_position(valid: torch.Tensor) -> torch.Tensor:
    """Each pixel's distance from its silhouette's centroid over the silhouette's largest
    (``(V, H, W)`` bool in, ``(V, H, W)`` float out: 0 at the centroid, 1 at the farthest
    silhouette pixel)."""
    V, H, W = valid.shape
    ys, xs = torch.meshgrid(
        torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij"
    )
    out = []
    for k in range(V):
        m = valid[k]
        r = ((ys - ys[m].mean()) ** 2 + (xs - xs[m].mean()) ** 2).sqrt()
        out.append(r / r[m].max().clamp_min(1e-9))
    return torch.stack(out)


def shift_profile(
    shape_name: str, size: int, noise_px: float, window: int, cfg: PNCConfig, seed: int,
    offsets: tuple[float, ...], bands: tuple[float, ...], ior: float = 1.5,
) -> dict:  # fmt: skip
    """The energy profile along the common offset for one denoising ``window`` (0: none)."""
    rig = SyntheticRig(width=size, height=size)
    gts = [trace_view(SHAPES[shape_name](), rig, ior, a) for a in (0.0, math.pi)]
    gen = torch.Generator().manual_seed(seed)
    views = [
        view_correspondences(g, rig, noise_px=noise_px, generator=gen).to(dtype=torch.float32)
        for g in gts
    ]
    d_true = torch.stack([g.depth for g in gts]).float()
    v_true = torch.stack([g.valid for g in gts])
    cfg = cfg.replace(denoise_window=window)
    prepared = _prepare_views(views, cfg)
    d_out, radius = initial_depths(prepared)
    level = PNCLevel.build(
        prepared, d_true[v_true].median(), cfg.pca_min_valid,
        seg_ref=cfg.segment_weight * float(radius),
    )  # fmt: skip
    d_truth = torch.where(v_true, d_true, d_out.float())
    rad = radial_position(v_true).reshape(2, -1)
    rows: dict[float, dict] = {b: {} for b in bands}
    at_truth: dict = {}
    for off in offsets:
        depths = d_truth + off * v_true
        level.reset_cache()
        with torch.no_grad():
            config_energy(depths, torch.tensor(ior), level, cfg)  # warms the casts' starts
            _, t = config_energy(depths, torch.tensor(ior), level, cfg)
        rp = rad[t.view, t.pix]
        for b in bands:
            sel = rp <= b
            e = torch.cat([t.e_front[sel & t.ok_front], t.e_back[sel & t.ok_back]])
            rows[b][off] = float(e.mean()) if e.numel() else math.nan
        if off == 0.0:
            e = torch.cat([t.e_front[t.ok_front], t.e_back[t.ok_back]]).double()
            q = torch.tensor([0.5, 0.9, 0.99])
            at_truth = {
                "terms": int(e.numel()),
                "quantiles_50_90_99": [float(x) for x in torch.quantile(e, q.double())],
                "share_above_0.01": float((e > 0.01).double().mean()),
            }
    return {
        "shape": shape_name, "size": size, "noise_px": noise_px, "window": window,
        "profile": {str(b): {str(o): v for o, v in r.items()} for b, r in rows.items()},
        "lowest_offset": {str(b): min(r, key=r.get) for b, r in rows.items()},
        "at_truth": at_truth,
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--shape", default="lens", choices=sorted(SHAPES))
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--noise", type=float, default=0.5, help="screen-point noise (px)")
    ap.add_argument("--windows", type=int, nargs="+", default=[7], help="denoising windows")
    ap.add_argument("--offsets", type=float, nargs="+", default=list(OFFSETS), help="metres")
    ap.add_argument("--bands", type=float, nargs="+", default=list(BANDS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--config", default="configs/surface/quick64r1.yaml")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default="bench_out/surface_shift_profile.json")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    base = load_yaml_mapping(args.config, "PNC config") if args.config else {}
    cfg = PNCConfig.from_dict(deep_merge(base, parse_overrides(args.overrides)), args.config)
    offsets = tuple(sorted(set(args.offsets) | {0.0}))
    results = []
    print(f"{args.shape}, {args.size} px, {args.noise} px noise: mean PNC residual at the truth")
    print("shifted by a common offset (m; negative: towards the cameras), true index")
    print(f"{'window':>6} {'r <=':>5} " + " ".join(f"{o:>+9.3f}" for o in offsets) + "  lowest")
    for w in args.windows:
        r = shift_profile(
            args.shape, args.size, args.noise, w, cfg, args.seed, offsets, tuple(args.bands)
        )
        results.append(r)
        for b in args.bands:
            prof = r["profile"][str(b)]
            vals = " ".join(f"{prof[str(o)]:9.2e}" for o in offsets)
            print(f"{w:>6} {b:>5} {vals}  {r['lowest_offset'][str(b)]:+.3f}")
        at = r["at_truth"]
        q = ", ".join(f"{x:.2e}" for x in at["quantiles_50_90_99"])
        print(f"{'':>6} at the truth: {at['terms']} terms, residual 50/90/99 % {q}")
    print()
    print(f"{'figure':<44} {'value':>10}  target")
    for r in results:
        low = float(r["lowest_offset"][str(max(args.bands))])
        print(f"{'window ' + str(r['window']) + ': lowest offset (m)':<44} {low:>+10.3f}  0.000")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out, {"args": vars(args), "results": results})
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
