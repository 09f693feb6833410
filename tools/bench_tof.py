"""Benchmark of the ToF stage on simulated scenes: the paper's Table I and Fig. 12.

    python tools/bench_tof.py --fit            # pick thresholds on the training scenes, write
                                              # configs/tof/thresholds.yaml, then run the test
    python tools/bench_tof.py                  # test scenes with the thresholds file
    python tools/bench_tof.py --quick          # a few scenes (smoke)

Test sets: ``configs/tof/test_scenes.yaml`` (seeds 3000-3089, the default, held out: never looked
at while the method and its thresholds were developed) and, as a secondary row (``--also``),
``configs/tof/test_scenes_2000.yaml`` (seeds 2000-2089, the former test set; its failures were
inspected during development, so it is no longer unseen and its numbers are optimistic).

Prints a table (figure, value, target) and writes JSON (``--out``).

Threshold procedure (``--fit``, documented in docs/tof.md): the pipeline runs on the training
scenes with every check disabled (threshold -inf) and records the six scores of every matched
candidate. Positives are, per transparent instance, its largest candidate when its match in view
2 lies on the same object (a mismatched glass is right for the wrong reason and is left out);
negatives are every candidate of an opaque instance and every background candidate. A candidate is accepted when
all six scores exceed their thresholds, so the thresholds are fitted jointly: starting from the
most permissive values (every positive accepted), coordinate descent (3 passes over the six
checks, in 24 check orders, keeping the best) sets each threshold to the value minimising
``missed positives + 10 x accepted negatives`` of the whole cascade, choosing among equally good
values the highest (half-way below the lowest positive that must be kept: the target is no opaque
object classified transparent, so unseen negatives get as little room as possible). The
twist's upper bound (60 degrees, a mismatch) is fixed, not fitted.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from torchrecon.eval.detection import instance_records, rates  # noqa: E402
from torchrecon.geometry.transforms import se3_inverse, transform_points  # noqa: E402
from torchrecon.sim.tof import random_scene, robot_views  # noqa: E402
from torchrecon.tof.checks import CHECK_NAMES, CheckThresholds  # noqa: E402
from torchrecon.tof.pipeline import STAGES, ToFConfig, detect, load_config  # noqa: E402


def scene_list(path: Path) -> list[tuple[int, str, float, int]]:
    doc = yaml.safe_load(path.read_text())
    tables = doc.get("tables", ["bright", "dark"])
    out = []
    for i in range(int(doc["count"])):
        seed = int(doc["seed_start"]) + i
        out.append(
            (
                seed,
                tables[i % len(tables)],
                float(doc.get("transparent_fraction", 0.6)),
                seed + int(doc.get("noise_seed_offset", 0)),
            )
        )
    return out


def run_scenes(scenes, cfg: ToFConfig, log: bool = True):
    """Run the pipeline on scenes; returns per-scene records."""
    out = []
    for k, (seed, table, tf, noise_seed) in enumerate(scenes):
        scene, views = random_scene(seed, table=table, transparent_fraction=tf)
        T1, T2 = robot_views(**views)
        f1, f2, P, g1, g2 = scene.render_pair(T1, T2, seed=noise_seed)
        t0 = time.perf_counter()
        res = detect(f1, f2, P, cfg)
        dt = time.perf_counter() - t0
        dets = res.detections
        recs, background = instance_records(
            [d.region for d in dets],
            [d.verdict for d in dets],
            [d.stage for d in dets],
            STAGES,
            g1.object_id,
            scene.objects,
        )
        T_cam_world = se3_inverse(T1)
        errors = []
        for r in recs:
            if not (r.transparent and r.classified_transparent):
                continue
            obj = scene.objects[r.object_index]
            gt = transform_points(T_cam_world, torch.tensor([obj.centroid], dtype=T1.dtype))[
                0
            ].double()
            cands = [dets[j] for j in r.candidates if dets[j].verdict == "transparent"]
            best = max(cands, key=lambda d: int(d.region.sum()))
            cyl = best.cylinder
            blob_c = (
                best.points.double().mean(0) if best.points.shape[0] else torch.full((3,), math.nan)
            )
            errors.append(
                {
                    "kind": r.kind,
                    "centroid_error": float((cyl.center.cpu() - gt).norm()),
                    "height_error": abs(cyl.height - obj.height),
                    "radius_error": abs(cyl.radius - obj.radius),
                    "blob_centroid_error": float((blob_c.cpu() - gt).norm()),
                }
            )
        cand_scores = []
        owner = {j: r for r in recs for j in r.candidates}
        for j, d in enumerate(dets):
            if not d.scores_per_check:
                continue
            r = owner.get(j)
            # a match is correct when the view-2 region lies on the same object in view 2
            correct = False
            if r is not None and d.match is not None and d.match.target is not None:
                m2 = res.segmentation2.candidates[d.match.target].mask
                on_obj = int((m2 & (g2.object_id == r.object_index)).sum())
                correct = on_obj >= 0.3 * int(m2.sum())
            cand_scores.append(
                {
                    "correct_match": correct,
                    "label": "background"
                    if r is None
                    else ("transparent" if r.transparent else "opaque"),
                    "primary": r is not None and r.best_candidate == j,
                    "kind": None if r is None else r.kind,
                    "scores": {n: d.scores_per_check[n].score for n in CHECK_NAMES},
                }
            )
        out.append(
            {
                "seed": seed,
                "table": table,
                "time_s": dt,
                "records": recs,
                "background": [dets[j].verdict for j in background],
                "errors": errors,
                "cand_scores": cand_scores,
            }
        )
        if log:
            tr = sum(r.transparent for r in recs)
            det = sum(r.transparent and r.classified_transparent for r in recs)
            fp = sum((not r.transparent) and r.classified_transparent for r in recs)
            print(
                f"  scene {k + 1}/{len(scenes)} seed {seed} {table}: {tr} transparent, {det} detected, {fp} opaque as transparent, {dt:.2f}s",
                flush=True,
            )
    return out


def _cascade_cost(P, N, th, w_fp):
    """Missed positives + w_fp x accepted negatives of the AND of all checks."""
    acc_p = (P > th[None]).all(1)
    acc_n = (N > th[None]).all(1) if N.size else np.zeros(0, bool)
    return float((~acc_p).sum() + w_fp * acc_n.sum())


def fit_thresholds(
    results,
    w_fp: float = 10.0,
    passes: int = 3,
    orders_n: int = 24,
    twist_max: float = 60.0,
) -> tuple[CheckThresholds, dict]:
    """Coordinate descent on the six thresholds of the cascade (see the module docstring)."""
    P, N = [], []
    for sc in results:
        for c in sc["cand_scores"]:
            row = [c["scores"][n] if math.isfinite(c["scores"][n]) else -1e9 for n in CHECK_NAMES]
            if c["label"] == "transparent" and c["primary"] and c.get("correct_match", True):
                P.append(row)
            elif c["label"] in ("opaque", "background"):
                N.append(row)
    P, N = np.array(P, float), np.array(N, float).reshape(-1, len(CHECK_NAMES))
    if P.size == 0:
        raise SystemExit("no positive training candidates")
    hi = np.full(len(CHECK_NAMES), np.inf)
    hi[CHECK_NAMES.index("twist")] = twist_max
    Pa = np.where(P < hi[None], P, -1e9)  # a score above its upper bound fails the check
    Na = np.where(N < hi[None], N, -1e9)
    rng = np.random.default_rng(0)
    best_th, best_cost = None, np.inf
    orders = [list(range(len(CHECK_NAMES)))] + [
        list(rng.permutation(len(CHECK_NAMES))) for _ in range(orders_n - 1)
    ]
    for order in orders:
        th = P.min(0) - 1e-6  # start permissive: every positive accepted
        for _ in range(passes):
            for k in order:
                vals = np.unique(np.concatenate([P[:, k], N[:, k]]))
                cands = np.concatenate([[vals[0] - 1e-6], 0.5 * (vals[1:] + vals[:-1])])
                costs = []
                for c in cands:
                    t = th.copy()
                    t[k] = c
                    costs.append(_cascade_cost(Pa, Na, t, w_fp))
                costs = np.array(costs)
                best = np.flatnonzero(costs == costs.min())
                # among equally good thresholds the highest: every training positive kept is
                # kept, and as much room as possible is left to reject unseen negatives (the
                # target is no opaque object classified transparent)
                j = best.max()
                th[k] = cands[j]
        cost = _cascade_cost(Pa, Na, th, w_fp)
        if cost < best_cost:
            best_th, best_cost = th.copy(), cost
    th = best_th
    P, N = Pa, Na
    report = {
        "weight_false_positive": w_fp,
        "n_positive": int(P.shape[0]),
        "n_negative": int(N.shape[0]),
        "missed_positives": int((~(P > th[None]).all(1)).sum()),
        "accepted_negatives": int((N > th[None]).all(1).sum()) if N.size else 0,
        "per_check": {
            n: {
                "threshold": float(th[k]),
                "positives_above": float((P[:, k] > th[k]).mean()),
                "negatives_above": float((N[:, k] > th[k]).mean()) if N.size else 0.0,
                "max_negative": float(N[:, k].max()) if N.size else None,
                "min_positive": float(P[:, k].min()),
            }
            for k, n in enumerate(CHECK_NAMES)
        },
    }
    return CheckThresholds(
        **{n: float(th[k]) for k, n in enumerate(CHECK_NAMES)}, twist_max=twist_max
    ), report


def summarise(results) -> dict:
    recs = [r for sc in results for r in sc["records"]]
    rt = rates(recs, STAGES)
    errs = [e for sc in results for e in sc["errors"]]
    times = [sc["time_s"] for sc in results]
    bg = [v for sc in results for v in sc["background"]]

    def med(key, kinds=None):
        v = [
            e[key] for e in errs if (kinds is None or e["kind"] in kinds) and math.isfinite(e[key])
        ]
        return statistics.median(v) if v else float("nan")

    return {
        "scenes": len(results),
        "tables": {t: sum(sc["table"] == t for sc in results) for t in ("bright", "dark")},
        "objects_per_scene": [
            min(len(sc["records"]) for sc in results),
            max(len(sc["records"]) for sc in results),
        ],
        "table_I": rt,
        "per_kind": {
            k: {
                "count": sum(r.kind == k for r in recs),
                "classified_transparent": sum(
                    r.kind == k and r.classified_transparent for r in recs
                ),
            }
            for k in sorted({r.kind for r in recs})
        },
        "background_candidates": len(bg),
        "background_as_transparent": sum(v == "transparent" for v in bg),
        "median_centroid_error_m": med("centroid_error"),
        "median_height_error_m": med("height_error"),
        "median_centroid_error_glasses_m": med("centroid_error", {"glass", "plastic_mug"}),
        "median_height_error_glasses_m": med("height_error", {"glass", "plastic_mug"}),
        "median_blob_centroid_error_m": med("blob_centroid_error"),
        "n_reconstructed": len(errs),
        "time_per_pair_s": {
            "median": statistics.median(times),
            "mean": statistics.mean(times),
            "max": max(times),
        },
        "torch_threads": torch.get_num_threads(),
    }


def print_table(s: dict) -> None:
    t, o = s["table_I"]["transparent"], s["table_I"]["opaque"]
    rows = [
        (
            "scenes (bright/dark)",
            f"{s['scenes']} ({s['tables']['bright']}/{s['tables']['dark']})",
            ">= 20",
        ),
        ("transparent instances", t["count"], ">= 100"),
        ("opaque instances", o["count"], ">= 40"),
        ("transparent detected", f"{100 * t['rate_transparent']:.1f}%", ">= 80% (paper 55.2%)"),
        ("opaque classified transparent", f"{100 * o['rate_transparent']:.1f}%", "0% (paper 0%)"),
        (
            "background candidates as transparent",
            f"{s['background_as_transparent']}/{s['background_candidates']}",
            "0",
        ),
        (
            "median centroid error, all detected",
            f"{100 * s['median_centroid_error_m']:.2f} cm",
            "<= 1.5 cm",
        ),
        (
            "median height error, all detected",
            f"{100 * s['median_height_error_m']:.2f} cm",
            "<= 2 cm",
        ),
        (
            "median centroid error, glasses+mugs",
            f"{100 * s['median_centroid_error_glasses_m']:.2f} cm",
            "<= 1.5 cm",
        ),
        (
            "median height error, glasses+mugs",
            f"{100 * s['median_height_error_glasses_m']:.2f} cm",
            "<= 2 cm",
        ),
        (
            "median blob-centroid error (paper's blob)",
            f"{100 * s['median_blob_centroid_error_m']:.2f} cm",
            "-",
        ),
        (
            "time per view pair (median)",
            f"{s['time_per_pair_s']['median']:.3f} s",
            f"<= 0.5 s ({s['torch_threads']} threads)",
        ),
    ]
    w = max(len(r[0]) for r in rows)
    print(f"{'figure':<{w}}  {'value':>16}  target")
    for name, val, tgt in rows:
        print(f"{name:<{w}}  {str(val):>16}  {tgt}")
    print("\nFig. 12: candidates surviving each stage (instances)")
    print(f"{'stage':<12} {'transparent':>12} {'opaque':>8}")
    for st in STAGES:
        print(f"{st:<12} {t['survivors'][st]:>12} {o['survivors'][st]:>8}")
    print(
        "\nper kind: "
        + ", ".join(
            f"{k} {v['classified_transparent']}/{v['count']}" for k, v in s["per_kind"].items()
        )
    )


def write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", default=str(ROOT / "configs/tof/train_scenes.yaml"))
    ap.add_argument("--test", default=str(ROOT / "configs/tof/test_scenes.yaml"))
    ap.add_argument(
        "--also",
        default=str(ROOT / "configs/tof/test_scenes_2000.yaml"),
        help="secondary test set, reported separately ('' to skip; skipped with --quick)",
    )
    ap.add_argument("--thresholds", default=str(ROOT / "configs/tof/thresholds.yaml"))
    ap.add_argument(
        "--fit", action="store_true", help="pick thresholds on the training scenes first"
    )
    ap.add_argument("--fit-only", action="store_true", help="stop after writing the thresholds")
    ap.add_argument("--quick", action="store_true", help="only 6 test scenes")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default="bench_tof.json")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    th_path = Path(args.thresholds)
    if args.fit:
        print("fitting thresholds on the training scenes ...")
        base = load_config(th_path) if th_path.is_file() else ToFConfig()
        open_cfg = replace(base, checks=CheckThresholds(**{n: -math.inf for n in CHECK_NAMES}))
        train = run_scenes(scene_list(Path(args.train)), open_cfg)
        th, report = fit_thresholds(train)
        cfg = replace(base, checks=th)
        cfg.info = {
            "procedure": "tools/bench_tof.py --fit: coordinate descent over the six thresholds minimising missed positives + 10 x accepted negatives of the whole cascade on the training scenes (24 check orders); ties broken toward the highest threshold; positives are correctly matched transparent candidates; twist < 60 deg fixed",
            "training_scenes": Path(args.train).name,
            "fit": report,
        }
        doc = cfg.to_dict()
        write_atomic(
            th_path,
            "# Written by tools/bench_tof.py --fit (see docs/tof.md).\n"
            + yaml.safe_dump(doc, sort_keys=False),
        )
        print(f"wrote {th_path}")
        print(
            f"  training: {report['n_positive']} positives, {report['n_negative']} negatives; "
            f"missed {report['missed_positives']}, accepted negatives {report['accepted_negatives']}"
        )
        for n, r in report["per_check"].items():
            print(
                f"  {n:<12} threshold {r['threshold']:.4g} (positives above {100 * r['positives_above']:.0f}%, "
                f"negatives above {100 * r['negatives_above']:.0f}%)"
            )
        if args.fit_only:
            return 0
    cfg = load_config(th_path) if th_path.is_file() else ToFConfig()
    scenes = scene_list(Path(args.test))
    if args.quick:
        scenes = scenes[:6]
    print(f"test scenes ({Path(args.test).name}) ...")
    test = run_scenes(scenes, cfg)
    s = summarise(test)
    print()
    print_table(s)
    s_also = None
    if args.also and not args.quick:
        print(f"\nsecondary test scenes ({Path(args.also).name}, NO LONGER UNSEEN) ...")
        also = run_scenes(scene_list(Path(args.also)), cfg)
        s_also = summarise(also)
        print()
        print(f"secondary row: {Path(args.also).name} (no longer unseen, optimistic)")
        print_table(s_also)
    doc = {
        "test_set": Path(args.test).name,
        "summary": s,
        "secondary_set": Path(args.also).name if s_also is not None else None,
        "secondary_summary_no_longer_unseen": s_also,
        "thresholds": cfg.to_dict()["checks"],
        "note": "timings measured on a shared machine",
    }
    write_atomic(Path(args.out), json.dumps(doc, indent=1, default=float))
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
