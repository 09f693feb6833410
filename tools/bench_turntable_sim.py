"""Time and coverage of the virtual lab's turntable scenes as full-model inputs.

For each turntable shape, :func:`torchrecon.fullmodel.simulate_turntable` traces every view once
(72 views at 256 x 256 by default) and the table gives the wall time, the silhouette size, the
share of silhouette pixels with a valid correspondence, why the others have none (total
internal reflection, a ray that leaves past the monitor) and how many interfaces the valid
pixels' rays crossed (2: one front and one back surface; 4 or more: the ray left and re-entered
the object).

    python tools/bench_turntable_sim.py                         # all shapes, 72 views, 256 x 256
    python tools/bench_turntable_sim.py --shapes ring --views 8 --size 64 --noise 0.5
    python tools/bench_turntable_sim.py --json out.json
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import torch

from torchrecon.fileio import atomic_write_json
from torchrecon.fullmodel import TURNTABLE_SHAPES, simulate_turntable, turntable_scene_path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--shapes", nargs="+", choices=TURNTABLE_SHAPES, default=list(TURNTABLE_SHAPES))
    p.add_argument("--views", type=int, default=72)
    p.add_argument("--size", type=int, default=256)
    p.add_argument("--noise", type=float, default=0.0, help="screen-point noise, monitor px")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", default=None, help="write the rows here")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"# {a.views} views at {a.size}x{a.size}, noise {a.noise} px, {a.threads} threads, "
        f"load average {load:.2f}, {platform.processor() or platform.machine()}"
    )
    head = (
        f"{'shape':9} {'faces':>6} {'time s':>7} {'sil px/view':>11} {'valid':>6} "
        f"{'TIR':>6} {'missed':>6} {'2 int.':>6} {'4+ int.':>7}"
    )
    print(head)
    rows = []
    for name in a.shapes:
        t0 = time.perf_counter()
        st = simulate_turntable(
            turntable_scene_path(name), n_views=a.views, size=a.size, noise_px=a.noise
        )
        dt = time.perf_counter() - t0
        v = st.views
        sil = v.silhouettes
        valid = torch.stack([c.valid for c in v.correspondences])
        n_sil = int(sil.sum())
        nint = st.n_interfaces
        tir = int((sil & (nint % 2 == 1)).sum())  # a ray that ends inside: TIR (or lost)
        row = {
            "shape": name,
            "faces": len(st.mesh.faces),
            "seconds": dt,
            "silhouette_px_per_view": n_sil / v.n_views,
            "valid_share": int(valid.sum()) / n_sil,
            "tir_share": tir / n_sil,
            "missed_share": 1 - (int(valid.sum()) + tir) / n_sil,
            "two_interfaces_share": int((valid & (nint == 2)).sum()) / max(1, int(valid.sum())),
            "four_plus_share": int((valid & (nint >= 4)).sum()) / max(1, int(valid.sum())),
            "load_average": load,
        }
        rows.append(row)
        print(
            f"{name:9} {row['faces']:6d} {dt:7.1f} {row['silhouette_px_per_view']:11.0f} "
            f"{row['valid_share']:6.3f} {row['tir_share']:6.3f} {row['missed_share']:6.3f} "
            f"{row['two_interfaces_share']:6.3f} {row['four_plus_share']:7.3f}"
        )
    if a.json:
        atomic_write_json(
            a.json, {"views": a.views, "size": a.size, "noise_px": a.noise, "rows": rows}
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
