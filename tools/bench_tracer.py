"""Benchmark of the virtual-lab tracer: rays/s through a glass sphere and a 10k-face mesh.

Prints a table (figure, value, target) and writes JSON (--out). Runs on 2 CPU threads.

    python tools/bench_tracer.py --out bench_tracer.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import torch

from torchrecon.sim import Scene, load_scene
from torchrecon.sim import shapes as S

ROOT = Path(__file__).resolve().parents[1]


def _view(scene_file: str, size: int, supersample: int) -> Scene:
    return load_scene(
        ROOT / "configs" / "scenes" / scene_file,
        overrides={"rig": {"camera": {"width": size, "height": size}}, "supersample": supersample},
    )


def _time_trace(scene: Scene, repeats: int) -> tuple[float, int, float]:
    """Best wall time of ``repeats`` traces, rays per trace (samples + centre rays), hit fraction."""
    best = float("inf")
    r = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        r = scene.trace()
        best = min(best, time.perf_counter() - t0)
    H, W, _, Sn = r.weight.shape
    n_rays = H * W * (Sn + 1)
    return best, n_rays, float(r.hit.double().mean())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--out", default=str(ROOT / "bench_out/bench_tracer.json"), help="JSON output path"
    )
    ap.add_argument("--size", type=int, default=256, help="square view size in pixels")
    ap.add_argument("--supersample", type=int, default=2, help="samples per pixel side")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument(
        "--torch-size", type=int, default=64, help="view size for the torch mesh fallback"
    )
    ap.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    ap.add_argument("--quick", action="store_true", help="small views, one repeat")
    args = ap.parse_args(argv)
    if args.quick:
        args.size, args.repeats, args.torch_size = 96, 1, 32
    torch.set_num_threads(args.threads)

    rows = []
    results: dict = {
        "threads": torch.get_num_threads(),
        "size": args.size,
        "supersample": args.supersample,
        "embree": S.HAS_EMBREE,
        "machine": platform.processor() or platform.machine(),
        "torch": torch.__version__,
        "load_average": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
    }

    sph = _view("sphere.yaml", args.size, args.supersample)
    t, n, hit = _time_trace(sph, args.repeats)
    results["sphere"] = {"seconds": t, "rays": n, "rays_per_s": n / t, "hit_fraction": hit}
    rows.append(("sphere: rays/s", f"{n / t:,.0f}", "-"))
    rows.append(
        (f"sphere: {args.size}x{args.size} view, S={args.supersample**2} (s)", f"{t:.2f}", "<= 10")
    )

    knot = _view("torus_knot.yaml", args.size, args.supersample)
    n_faces = knot.objects[0].shape.n_faces
    results["mesh_faces"] = n_faces
    if S.HAS_EMBREE:
        t, n, hit = _time_trace(knot, args.repeats)
        results["mesh_embree"] = {"seconds": t, "rays": n, "rays_per_s": n / t, "hit_fraction": hit}
        rows.append((f"mesh ({n_faces} faces, Embree): rays/s", f"{n / t:,.0f}", "-"))
        rows.append(
            (
                f"mesh: {args.size}x{args.size} view, S={args.supersample**2} (s)",
                f"{t:.2f}",
                "<= 10",
            )
        )
    # the pure-torch fallback (no Embree), on a smaller view
    small = _view("torus_knot.yaml", args.torch_size, args.supersample)
    small.objects[0].shape.backend = "torch"
    t, n, hit = _time_trace(small, 1)
    results["mesh_torch"] = {
        "size": args.torch_size,
        "seconds": t,
        "rays": n,
        "rays_per_s": n / t,
        "hit_fraction": hit,
    }
    rows.append((f"mesh ({n_faces} faces, torch fallback): rays/s", f"{n / t:,.0f}", "(fallback)"))
    est = args.size * args.size * (args.supersample**2 + 1) / (n / t)
    rows.append(
        (f"mesh torch fallback: {args.size}x{args.size} view est. (s)", f"{est:.1f}", "(fallback)")
    )
    results["mesh_torch"]["estimated_full_view_seconds"] = est

    w = max(len(r[0]) for r in rows)
    print(f"{'figure':<{w}}  {'value':>12}  target")
    for f, v, tgt in rows:
        print(f"{f:<{w}}  {v:>12}  {tgt}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=out.name + ".", suffix=".tmp")
    with os.fdopen(fd, "w") as fh:
        json.dump(results, fh, indent=2)
    os.chmod(tmp, 0o644)
    os.replace(tmp, out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
