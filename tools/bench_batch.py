"""Benchmark of ``torchrecon batch``: surface jobs on 1 and 2 local workers (and Ray, 2 CPUs).

Writes ``--jobs`` view pairs of a dataset config (``--size`` px) as correspondence files, runs
the same job list (a short PNC schedule, one thread per job) on each executor and reports the
jobs per second (after the workers started: ``batch.json``'s ``run_s``), the speed-up of two
workers over one (target >= 1.7) and whether the results are identical to the one-worker run.

    python tools/bench_batch.py --jobs 4 --size 48 [--ray]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from torchrecon.cli import main as cli_main
from torchrecon.data import DatasetConfig, OnTheFlyDataset, sample_views

SHORT = ["--scale", "0.3", "--set", "strides=[2, 1]", "--set", "iters=[60, 30]", "--set",
         "search_rounds=1", "--set", "refine_levels=[]", "--threads", "1"]  # fmt: skip


def _arrays(d: Path) -> dict:
    with np.load(d / "surface.npz") as z:
        return {k: z[k] for k in z.files if k != "header"}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--jobs", type=int, default=4)
    ap.add_argument("--size", type=int, default=48)
    ap.add_argument("--ray", action="store_true")
    ap.add_argument("--out", type=Path, default=Path("bench_out/batch"))
    args = ap.parse_args(argv)
    cfg = DatasetConfig(size=args.size, noise_px=(0.5, 0.5), ior=(1.5, 1.5))
    tmp = Path(tempfile.mkdtemp(prefix="bench_batch_"))
    fly = OnTheFlyDataset(cfg, args.jobs)
    jobs = []
    for i in range(args.jobs):
        v = sample_views(fly[i], cfg, torch.float32)
        (tmp / f"o{i}").mkdir()
        v[0].save(tmp / f"o{i}" / "front.npz")
        v[1].save(tmp / f"o{i}" / "back.npz")
        jobs.append({"name": f"o{i}", "command": "surface", "inputs": [f"o{i}"], "args": SHORT})
    path = tmp / "jobs.yaml"
    path.write_text(json.dumps({"format": "torchrecon.batch", "version": 1, "jobs": jobs}))
    runs = [("local-1", ["--workers", "1"]), ("local-2", ["--workers", "2"])]
    if args.ray:
        runs.append(("ray-2", ["--executor", "ray", "--workers", "2"]))
    res = {"jobs": args.jobs, "size": args.size, "load_start": os.getloadavg()}
    for name, flags in runs:
        t0 = time.perf_counter()
        rc = cli_main(["batch", str(path), "--out", str(tmp / name), *flags])
        t_all = time.perf_counter() - t0
        summary = json.loads((tmp / name / "batch.json").read_text())
        t = summary["run_s"]  # the jobs, after the workers started (startup_s)
        same = all(
            all(np.array_equal(a, b) for a, b in zip(_arrays(tmp / "local-1" / j["name"]).values(),
                                                     _arrays(tmp / name / j["name"]).values(),
                                                     strict=True))
            for j in jobs
        )  # fmt: skip
        res[name] = {"rc": rc, "seconds": t, "startup_s": summary["startup_s"], "total_s": t_all,
                     "jobs_per_s": args.jobs / t, "same_as_local_1": same,
                     "load": os.getloadavg()}  # fmt: skip
        print(f"{name}: {args.jobs / t:.3g} jobs/s ({t:.1f} s; workers started in "
              f"{summary['startup_s']:.1f} s before), identical to local-1: {same}, "
              f"load {os.getloadavg()}", flush=True)  # fmt: skip
    for name in list(res):
        if name.endswith("-2"):
            res[f"speedup_{name}"] = res[name]["jobs_per_s"] / res["local-1"]["jobs_per_s"]
            print(f"speed-up {name} / local-1: {res[f'speedup_{name}']:.2f} (target >= 1.7)")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_batch.json").write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
