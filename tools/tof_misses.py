"""Why the transparent objects lost at matching ("no match in view 2") were lost.

    python tools/tof_misses.py                          # test seeds of configs/tof/families.yaml
    python tools/tof_misses.py --test-seeds 400 412 --classic-test-seeds 3400 3412 --out DIR

For every transparent instance of the test seeds whose furthest candidate has no match in view 2
under the thresholds file (the shipped gate included), the pipeline is run again on the cached
pair (``tools/bench_tof.py``'s cache) and the miss is classified by what view 2 shows:

- ``not segmented in view 2``: no view-2 candidate holds 30 % of the object's view-2 image (the
  omitted view-2 regions on it are listed with their reason, and how much of the image lies
  beyond the table);
- ``outside the search window``: a view-2 candidate holds it, but its centroid lies farther than
  ``match.search_radius`` from the prediction;
- ``no alignment accepted``: the object's view-2 candidate lies within the window, and no
  alignment of it reached ``min_ecc`` and ``min_overlap`` (the template's score map at the
  object's place and its peak are printed).

For each miss the matching is run once more with its diagnostic trace
(``match_candidate(..., trace=[])``): every alignment tried (intensity, outline, outline band,
view 2's image) on the object's view-2 candidates is printed with the margin of each
acceptance test (ECC - ``min_ecc``, overlap - ``min_overlap``, the centroid rays' height +
``max_centroid_below``, their gap) and the test that refused it, and the in-place
correlations.

One PNG per miss (``--out``): view 1 (the candidate in red, the object in green), view 2 (the
prediction, the search window, the view-2 candidates in blue, the object in green) and the
template's score map over the window (the object's offset marked), and ``misses.json``.

    python tools/tof_misses.py --sets 100 200 300 400 500 600 700

tabulates instead, for each seed set S (test seeds S .. S+11 of every family, classic
3000+S ..), the bench's bucket of every transparent instance not found (where it was lost,
``tools/bench_tof.py``'s ``miss_reasons``; the gate's refusals in one bucket) and the
false positives, under the thresholds file, from the bench's cache: one row per set and a
total (``buckets.json`` under ``--out``). With ``--lofo`` each row also gives the learned gate's
leave-one-family-out row (trained on the fit seeds of the other families and classic, as
``tools/bench_tof.py``'s ``gate unseen`` rows) and lists what it accepts that is not transparent.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import torch
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

import bench_tof as B  # noqa: E402

from torchrecon.fileio import atomic_write_bytes, atomic_write_text  # noqa: E402
from torchrecon.tof.match import (  # noqa: E402
    _to_u8_mask,
    apply_homography,
    match_candidate,
    plane_homography,
    static_dark,
    template_scores,
)
from torchrecon.tof.pipeline import detect, load_config  # noqa: E402
from torchrecon.tof.table import fit_table  # noqa: E402


def _grey(x: np.ndarray) -> np.ndarray:
    x = np.nan_to_num(x, nan=0.0)
    hi = float(np.quantile(x, 0.995)) or 1.0
    g = (np.clip(x / hi, 0, 1) * 255).astype(np.uint8)
    return np.dstack([g, g, g])


def _outline(img: np.ndarray, mask: np.ndarray, colour) -> None:
    m = mask.astype(np.uint8)
    edge = m & ~cv2.erode(m, np.ones((3, 3), np.uint8))
    img[edge > 0] = colour


def diagnose(spec: dict, inst_index: int, cand_index: int, cfg, cache: Path) -> dict:
    """What view 2 shows of one missed instance (see the module docstring)."""
    scene, f1, f2, P, T1, id1, id2 = B.render(spec, cache)
    res = detect(f1, f2, P, cfg)
    recs, _ = B.instance_records(
        [d.region for d in res.detections],
        [d.verdict for d in res.detections],
        [d.stage for d in res.detections],
        B.STAGES,
        id1,
        scene.objects,
    )
    obj = recs[inst_index].object_index
    det = res.detections[cand_index]
    cand = res.segmentation1.candidates[cand_index]
    truth2 = (id2 == obj).cpu().numpy()
    table2 = fit_table(f2, cfg.table)
    seg2 = res.segmentation2
    H = det.match.H.detach().cpu().numpy()
    pred = apply_homography(det.match.H, torch.tensor([cand.centroid], dtype=torch.float64))[0]
    pred = pred.numpy()
    out = {
        "family": spec["family"],
        "seed": spec["seed"],
        "kind": recs[inst_index].kind,
        "candidate_px": cand.area,
        "object_px_view1": int((id1 == obj).sum()),
        "object_px_view2": int(truth2.sum()),
        "prediction_uv": [round(float(x), 1) for x in pred],
        "reason": det.match.reason,
    }
    if not truth2.any():
        out["cause"] = "not in view 2"
        return out
    ys, xs = np.nonzero(truth2)
    t_uv = np.array([xs.mean(), ys.mean()])
    out["object_uv_view2"] = [round(float(x), 1) for x in t_uv]
    out["object_beyond_table_view2"] = round(float(table2.beyond.cpu().numpy()[truth2].mean()), 2)
    covering = [
        (k, int((c.mask.cpu().numpy() & truth2).sum()), c.area)
        for k, c in enumerate(seg2.candidates)
        if bool((c.mask.cpu().numpy() & truth2).any())
    ]
    out["view2_candidates_on_object"] = covering
    out["view2_omitted_on_object"] = [
        (c.omitted, int((c.mask.cpu().numpy() & truth2).sum()), c.area)
        for c in seg2.omitted
        if bool((c.mask.cpu().numpy() & truth2).any())
    ]
    holds = [k for k, n, a in covering if n >= 0.3 * truth2.sum() or n >= 0.3 * a]
    # the template's score map over the window (as the matching computes it)
    p = cfg.match
    tmpl = res.segmentation1.enhanced.detach().cpu().numpy().astype(np.float32)
    inp = seg2.enhanced.detach().cpu().numpy().astype(np.float32)
    Hh, Ww = inp.shape
    tmpl_w = cv2.warpPerspective(tmpl, H, (Ww, Hh), flags=cv2.INTER_LINEAR, borderValue=1.0)
    tmask_w = cv2.warpPerspective(
        _to_u8_mask(cand.mask, p.template_margin), H, (Ww, Hh), flags=cv2.INTER_NEAREST
    )
    scores = template_scores(tmpl_w, inp, tmask_w, p.search_radius, p.ecc_blur)
    off = t_uv - pred
    if scores is not None:
        r = (scores.shape[0] - 1) // 2
        iy, ix = np.unravel_index(int(np.argmax(scores)), scores.shape)
        out["score_peak"] = [int(ix - r), int(iy - r), round(float(scores[iy, ix]), 2)]
        ox, oy = int(round(off[0])), int(round(off[1]))
        if abs(ox) <= r and abs(oy) <= r:
            out["score_at_object"] = round(float(scores[oy + r, ox + r]), 2)
    # the alignments the matching tried (its trace), and the best one near the object: the
    # margins of each acceptance test (ECC - min_ecc, overlap - min_overlap, the centroid
    # rays' height + max_centroid_below; negative: the test that refused it)
    table1 = fit_table(f1, cfg.table)
    ignore = tuple(t.beyond | (t.height > cfg.table.object_height) for t in (table1, table2))
    trace: list[dict] = []
    match_candidate(
        f1,
        f2,
        cand,
        seg2,
        P.to(torch.float64),
        res.segmentation1.enhanced,
        cfg.match,
        ignore,
        table1.normal,
        table1.offset,
        trace=trace,
    )
    near = [t for t in trace if t["start"] != "in_place" and (t["k"] in holds or t["k"] is None)]
    out["in_place"] = [
        (t["plane"], *(round(float(x), 2) for x in t["ncc"]))
        for t in trace
        if t["start"] == "in_place"
    ]
    out["alignments_tried"] = len([t for t in trace if t["start"] != "in_place"])
    out["alignments_on_object"] = len(near)

    def margins(t: dict) -> dict:
        """One alignment with the margin of each test (negative: the test refused it)."""
        mask_stage = t["start"] == "outline" and str(t["refused"]).startswith("mask ECC")
        lo = p.min_mask_ecc if mask_stage else p.min_ecc
        return {
            "start": t["start"] + (" (mask ECC)" if mask_stage else ""),
            "k": t["k"],
            "refused": t["refused"],
            "ecc": round(t["ecc"], 3),
            "ecc_margin": round(t["ecc"] - lo, 3),
            "overlap_margin": round(t["overlap"] - p.min_overlap, 3),
            "height_cm": round(100 * t["height"], 1),
            "below_margin_cm": round(100 * (t["height"] + p.max_centroid_below), 1),
            "gap_cm": round(100 * t["gap"], 1),
        }

    out["on_object"] = [margins(t) for t in near]
    inten = [t for t in near if t["start"] == "intensity" and math.isfinite(t["ecc"])]
    if inten:
        out["best_on_object"] = margins(max(inten, key=lambda t: t["ecc"]))
    if not holds:
        out["cause"] = "not segmented in view 2"
    elif min(math.hypot(*(np.array(seg2.candidates[k].centroid) - pred)) for k in holds) > (
        p.search_radius
    ):
        out["cause"] = "outside the search window"
    else:
        out["cause"] = "no alignment accepted"
    out["object_offset_px"] = round(float(np.hypot(*off)), 1)
    # the picture: view 1, view 2, the score map
    a = _grey(f1.amplitude.cpu().numpy())
    _outline(a, (id1 == obj).cpu().numpy(), (0, 200, 0))
    _outline(a, cand.mask.cpu().numpy(), (0, 0, 255))
    b = _grey(f2.amplitude.cpu().numpy())
    for c in seg2.candidates:
        _outline(b, c.mask.cpu().numpy(), (255, 120, 0))
    _outline(b, truth2, (0, 200, 0))
    cu, cv = int(round(pred[0])), int(round(pred[1]))
    cv2.circle(b, (cu, cv), int(p.search_radius), (0, 200, 255), 1)
    cv2.drawMarker(b, (cu, cv), (0, 0, 255), cv2.MARKER_CROSS, 7)
    panels = [a, b]
    if scores is not None:
        s = ((np.clip(scores, -1, 1) + 1) * 127.5).astype(np.uint8)
        s = cv2.applyColorMap(s, cv2.COLORMAP_VIRIDIS)
        r = (scores.shape[0] - 1) // 2
        ox, oy = int(round(off[0])) + r, int(round(off[1])) + r
        if 0 <= ox < s.shape[1] and 0 <= oy < s.shape[0]:
            cv2.drawMarker(s, (ox, oy), (0, 0, 255), cv2.MARKER_CROSS, 5)
        pad = np.zeros_like(a)
        pad[: s.shape[0], : s.shape[1]] = s
        panels.append(pad)
    out["image"] = np.concatenate(panels, 1)
    return out


def _bucket(why: str) -> str:
    """The bench's miss reason with the gate's probability and the wrong-match mark dropped."""
    why = why.replace(" (wrong match)", "")
    return "the gate" if why.startswith("classifier") else why


def gate_and_open(cfg):
    """The shipped gate (or None) and the configuration with every check open, as the bench."""
    gate = (
        (B.CandidateClassifier.from_params(cfg.classify), cfg.classify)
        if cfg.classify.enabled
        else None
    )
    return gate, B.open_config(cfg)


def lofo_gates(args, cfg, cfg_open, cache: Path) -> tuple[dict[str, B.Gate], object]:
    """The learned gate trained without each family, and the checks it runs with.

    The bench's leave-one-family-out rows: each family's gate is trained on the other families'
    and classic's fit seeds; the physical checks are the defaults with the twist's bound of the
    file's checks.
    """
    doc = yaml.safe_load(Path(args.families).read_text())
    fit = [B.record_scene(spec, cfg_open, cache) for spec in B.scene_specs(doc, "fit", False)]
    about = cfg.classify.twist_ok_about_normal
    lofo: dict[str, B.Gate] = {}
    for fam in doc["families"]:
        train = [sc for sc in fit if sc["family"] != fam]
        lofo[fam] = B.gate_from_records(train, cfg.classify.min_probability, about)[0]
    twist = cfg.checks.twist_max_about_normal
    return lofo, replace(B.physical_thresholds(), twist_max_about_normal=twist)


def bucket_table(args) -> int:
    """The miss buckets and false positives of several seed sets (``--sets``)."""
    cfg = load_config(args.thresholds)
    th = cfg.checks
    gate, cfg_open = gate_and_open(cfg)
    cache = Path(args.cache)
    rows: dict[int, dict] = {}
    lofo, th_gate = lofo_gates(args, cfg, cfg_open, cache) if args.lofo else ({}, None)
    for S in args.sets:
        doc = yaml.safe_load(Path(args.families).read_text())
        doc["test_seeds"] = [S, S + 12]
        if doc.get("classic"):
            doc["classic"]["test_seeds"] = [3000 + S, 3012 + S]
        scenes = [
            B.record_scene(spec, cfg_open, cache) for spec in B.scene_specs(doc, "test", False)
        ]
        if args.records:
            # every candidate's record of the set (the bench's record_scene), for offline study
            Path(args.out).mkdir(parents=True, exist_ok=True)
            atomic_write_text(
                Path(args.out) / f"records_{S}.json", json.dumps(scenes, default=float)
            )
        new = [sc for sc in scenes if sc["family"] != "classic"]
        e = B.evaluate(new, th, gate)
        ec = B.evaluate([sc for sc in scenes if sc["family"] == "classic"], th, gate)
        buckets: dict[str, int] = {}
        for k, v in B.miss_reasons(new, th, gate).items():
            buckets[_bucket(k)] = buckets.get(_bucket(k), 0) + v
        if lofo:
            lf = {
                "found": 0,
                "found_near": 0,
                "opaque": 0,
                "patch": 0,
                "background": 0,
                "accepted": [],
            }
            for fam, g in lofo.items():
                scs = [sc for sc in new if sc["family"] == fam]
                el = B.evaluate(scs, th_gate, g)
                lf["found"] += el["found"]
                lf["found_near"] += el["found_near"]
                for k in ("opaque", "patch", "background"):
                    lf[k] += el["fp"][k]
                for sc in scs:
                    for c, a in zip(sc["candidates"], B.accepted_in(sc, th_gate, g)):
                        if a and c["label"] != "transparent":
                            kind = (
                                "background"
                                if c["label"] == "background"
                                else sc["instances"][c["instance"]]["kind"]
                            )
                            lf["accepted"].append(
                                f"{fam} {sc['seed']} {kind} {c['area']} px, p "
                                f"{B.probability(c, g):.2f}"
                            )
            print(
                f"  leave-one-family-out gate: {lf['found']}/{e['transparent']} found "
                f"({lf['found_near']} within 5 cm), FP opaque "
                f"{lf['opaque']} patch {lf['patch']} background {lf['background']}"
                + (f" ({'; '.join(lf['accepted'])})" if lf["accepted"] else ""),
                flush=True,
            )
        rows[S] = {
            "found": e["found"],
            "found_near": e["found_near"],
            "transparent": e["transparent"],
            "fp": e["fp"],
            "classic_found": ec["found"],
            "classic_transparent": ec["transparent"],
            "classic_fp": ec["fp"],
            "buckets": buckets,
            **({"lofo": lf} if lofo else {}),
        }
        print(
            f"{S}-{S + 11}: {e['found']}/{e['transparent']} found ({e['found_near']} within 5 cm), "
            f"FP opaque {e['fp']['opaque']} "
            f"patch {e['fp']['patch']} background {e['fp']['background']}; classic "
            f"{ec['found']}/{ec['transparent']}, FP {ec['fp']['opaque']} / {ec['fp']['patch']} "
            f"/ {ec['fp']['background']}",
            flush=True,
        )
    names = sorted(
        {k for r in rows.values() for k in r["buckets"]},
        key=lambda k: -sum(r["buckets"].get(k, 0) for r in rows.values()),
    )
    print("\n| where lost (new families) | " + " | ".join(str(S) for S in rows) + " | all |")
    print("|---|" + "---|" * (len(rows) + 1))
    for k in names:
        v = [r["buckets"].get(k, 0) for r in rows.values()]
        print(f"| {k} | " + " | ".join(map(str, v)) + f" | {sum(v)} |")
    tot = [r["transparent"] - r["found"] for r in rows.values()]
    print("| **all misses** | " + " | ".join(map(str, tot)) + f" | {sum(tot)} |")
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "buckets.json", json.dumps(rows, indent=1, default=float))
    print(f"wrote {out_dir / 'buckets.json'}")
    return 0


def static_study(args) -> int:
    """Per pixel, how much of each accepted region is dark at the same table point in both
    views (``--static``; :func:`torchrecon.tof.match.static_dark`), for the regions of objects'
    shadows and for the background false positives, and what removing those pixels would leave.

    For every pair of the sets the bench's open run is recorded (``record_scene``: the same
    candidates, labels and acceptance as the bench) and, for each candidate the shipped
    thresholds and gate accept (and each one of the leave-one-family-out gate accepts that is
    not transparent, with ``--lofo``), the static share at each ``--static`` level, whether
    fewer than ``segment.min_area`` pixels would be left (the region would vanish), and the
    heights above view 1's table of its static pixels (the depth channel: a dark albedo keeps
    the table's depth, a shadow's is displaced).
    """
    cfg = load_config(args.thresholds)
    th = cfg.checks
    gate, cfg_open = gate_and_open(cfg)
    cache = Path(args.cache)
    levels = list(args.static)
    caught: dict = {}
    run_detect = B.detect

    def detect_kept(*a, **k):
        caught["res"], caught["args"] = run_detect(*a, **k), a
        return caught["res"]

    B.detect = detect_kept
    lofo, th_gate = lofo_gates(args, cfg, cfg_open, cache) if args.lofo else ({}, None)
    out = []
    pixels: dict = {}
    for S in args.sets:
        doc = yaml.safe_load(Path(args.families).read_text())
        doc["test_seeds"] = [S, S + 12]
        if doc.get("classic"):
            doc["classic"]["test_seeds"] = [3000 + S, 3012 + S]
        for spec in B.scene_specs(doc, "test", False):
            sc = B.record_scene(spec, cfg_open, cache)
            res, (f1, f2, P) = caught["res"], caught["args"][:3]
            acc = B.accepted_in(sc, th, gate)
            acc_l = (
                B.accepted_in(sc, th_gate, lofo[sc["family"]])
                if sc["family"] in lofo
                else [False] * len(acc)
            )
            if not any(acc) and not any(acc_l):
                continue
            t1 = fit_table(f1, cfg.table, "view 1")
            t2 = fit_table(f2, cfg.table, "view 2")
            P64 = P.to(torch.float64)
            Ht = plane_homography(f1.K, f2.K, P64, t1.normal, -t1.offset * t1.normal)
            ignore2 = t2.beyond | (t2.height > cfg.table.object_height)
            maps = {
                lv: static_dark(
                    res.segmentation1.enhanced, res.segmentation2.enhanced, Ht, lv, ignore2
                )
                for lv in levels
            }
            h1 = t1.height
            e1 = res.segmentation1.enhanced.detach().cpu().numpy().astype(np.float32)
            e2 = res.segmentation2.enhanced.detach().cpu().numpy().astype(np.float32)
            # view 2's ratio at each view-1 pixel's table point (as static_dark reads it)
            e2at = cv2.warpPerspective(
                e2,
                Ht.numpy(),
                (e1.shape[1], e1.shape[0]),
                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                borderValue=float("nan"),
            )
            for c, d, a, al in zip(sc["candidates"], res.detections, acc, acc_l):
                if not a and not (al and c["label"] != "transparent"):
                    continue
                m = d.region
                kind = "shadow" if c["label"] == "transparent" else c["label"]
                if c["label"] == "opaque":
                    kind = sc["instances"][c["instance"]]["kind"]
                rec = {
                    "family": sc["family"],
                    "seed": sc["seed"],
                    "label": kind,
                    "accepted": bool(a),
                    "lofo_only": bool(al and not a),
                    "area": int(m.sum()),
                }
                for lv, st in maps.items():
                    sm = st & m
                    rec[f"static_{lv:g}"] = float(sm.sum()) / max(int(m.sum()), 1)
                    rec[f"vanish_{lv:g}"] = int((m & ~st).sum()) < cfg.segment.min_area
                    hs = h1[sm & torch.isfinite(h1)]
                    rec[f"height_static_{lv:g}"] = float(hs.median()) if hs.numel() else None
                    # per pixel: the heights and the two views' ratio difference, pooled
                    pool = pixels.setdefault((kind == "shadow", lv), ([], []))
                    pool[0].append(hs.cpu().numpy())
                    smn = sm.cpu().numpy()
                    pool[1].append(np.abs(e1[smn] - e2at[smn]))
                out.append(rec)
        print(f"{S}-{S + 11}: {len(out)} regions so far", flush=True)
    B.detect = run_detect
    print("\n| regions | count | " + " | ".join(
        f"static share at {lv:g} (10 / 50 / 90 %) | vanish at {lv:g}" for lv in levels) + " |")  # fmt: skip
    print("|---|---|" + "---|---|" * len(levels))
    groups = {
        "accepted, an object's shadow": lambda r: r["accepted"] and r["label"] == "shadow",
        "accepted, background": lambda r: r["accepted"] and r["label"] == "background",
        "accepted, opaque or patch": lambda r: (
            r["accepted"] and r["label"] not in ("shadow", "background")
        ),
        "leave-one-family-out only, not transparent": lambda r: r["lofo_only"],
    }
    for name, sel in groups.items():
        rs = [r for r in out if sel(r)]
        cells = []
        for lv in levels:
            v = np.array([r[f"static_{lv:g}"] for r in rs]) if rs else np.zeros(0)
            q = np.percentile(v, [10, 50, 90]) if v.size else [math.nan] * 3
            cells.append(" / ".join(f"{x:.2f}" for x in q))
            cells.append(str(sum(r[f"vanish_{lv:g}"] for r in rs)))
        print(f"| {name} | {len(rs)} | " + " | ".join(cells) + " |")
    for r in out:
        if r["label"] != "shadow":
            print(
                f"  {r['family']} {r['seed']} {r['label']} {r['area']} px"
                + (" (leave-one-family-out)" if r["lofo_only"] else "")
                + ": "
                + ", ".join(
                    f"static {r[f'static_{lv:g}']:.2f} at {lv:g}"
                    + (" (vanishes)" if r[f"vanish_{lv:g}"] else "")
                    for lv in levels
                )
            )
    for lv in levels:
        for name, sel in list(groups.items())[:2]:
            hs = [r[f"height_static_{lv:g}"] for r in out if sel(r)]
            hs = np.array([h for h in hs if h is not None])
            if hs.size:
                q = np.percentile(100 * hs, [10, 50, 90])
                print(
                    f"median height of the static pixels at {lv:g}, {name}: 10 / 50 / 90 % "
                    f"{q[0]:.2f} / {q[1]:.2f} / {q[2]:.2f} cm ({hs.size} regions)"
                )
    for (shadow, lv), (hs, de) in sorted(pixels.items(), key=lambda kv: (kv[0][1], not kv[0][0])):
        hs, de = np.concatenate(hs), np.concatenate(de)
        de = de[np.isfinite(de)]
        if hs.size and de.size:
            qh = np.percentile(100 * hs, [10, 50, 90])
            qd = np.percentile(de, [25, 50, 75])
            print(
                f"static pixels at {lv:g}, {'shadows' if shadow else 'the other regions'} "
                f"({hs.size} px): height 10 / 50 / 90 % {qh[0]:.2f} / {qh[1]:.2f} / {qh[2]:.2f} "
                f"cm; |ratio view 1 - view 2| 25 / 50 / 75 % {qd[0]:.3f} / {qd[1]:.3f} / "
                f"{qd[2]:.3f}"
            )
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "static.json", json.dumps(out, indent=1, default=float))
    print(f"wrote {out_dir / 'static.json'}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--families", default=str(ROOT / "configs/tof/families.yaml"))
    ap.add_argument("--thresholds", default=str(ROOT / "configs/tof/thresholds.yaml"))
    ap.add_argument("--test-seeds", type=int, nargs=2, metavar=("START", "STOP"))
    ap.add_argument("--classic-test-seeds", type=int, nargs=2, metavar=("START", "STOP"))
    ap.add_argument("--cache", default=str(ROOT / "bench_out/tof_cache"))
    ap.add_argument("--out", default=str(ROOT / "bench_out/tof_misses"))
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument(
        "--sets",
        type=int,
        nargs="+",
        metavar="S",
        help="tabulate the miss buckets of the seed sets S .. S+11 (classic 3000+S ..) instead",
    )
    ap.add_argument(
        "--lofo",
        action="store_true",
        help="with --sets: also the learned gate's leave-one-family-out rows of each set (the "
        "gate trained without the family, as tools/bench_tof.py's gate unseen rows)",
    )
    ap.add_argument(
        "--records",
        action="store_true",
        help="with --sets: also write each set's candidate records (records_S.json under --out)",
    )
    ap.add_argument(
        "--static",
        type=float,
        nargs="+",
        metavar="LEVEL",
        help="with --sets: instead, the share of each accepted region dark at the same table "
        "point in both views at these enhanced levels (static_dark), shadows against the "
        "background false positives (static.json under --out)",
    )
    args = ap.parse_args(argv)
    if args.threads < 1:
        ap.error(f"--threads: expected at least 1, found {args.threads}")
    torch.set_num_threads(args.threads)
    if args.sets and args.static:
        return static_study(args)
    if args.sets:
        return bucket_table(args)
    doc = yaml.safe_load(Path(args.families).read_text())
    if args.test_seeds:
        doc["test_seeds"] = list(args.test_seeds)
    if args.classic_test_seeds and doc.get("classic"):
        doc["classic"]["test_seeds"] = list(args.classic_test_seeds)
    cfg = load_config(args.thresholds)
    gate, cfg_open = gate_and_open(cfg)
    cache = Path(args.cache)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    found = []
    for spec in B.scene_specs(doc, "test", False):
        sc = B.record_scene(spec, cfg_open, cache)
        for i, inst in enumerate(sc["instances"]):
            if not inst["transparent"]:
                continue
            mine = [(j, c) for j, c in enumerate(sc["candidates"]) if c["instance"] == i]
            if not mine:
                continue
            losses = [(B._loss(c, cfg.checks, gate), j, c) for j, c in mine]
            (rank, why), j, c = max(losses, key=lambda x: (x[0][0], x[2]["area"]))
            if why != "no match in view 2":
                continue
            d = diagnose(spec, i, j, cfg, cache)
            img = d.pop("image", None)
            name = f"{spec['family']}_{spec['seed']}_{i}.png"
            if img is not None:
                big = cv2.resize(img, None, fx=3, fy=3, interpolation=cv2.INTER_NEAREST)
                ok, buf = cv2.imencode(".png", big)
                if ok:
                    atomic_write_bytes(out_dir / name, buf.tobytes())
                    d["png"] = name
            found.append(d)
            print(
                f"{d['family']} {d['seed']} {d['kind']} ({d['candidate_px']} of "
                f"{d['object_px_view1']} px): {d['cause']}; prediction {d['prediction_uv']}, "
                f"object in view 2 at {d.get('object_uv_view2')} ({d.get('object_offset_px')} px "
                f"off, {100 * d.get('object_beyond_table_view2', 0):.0f} % beyond the table), "
                f"view-2 candidates on it {d.get('view2_candidates_on_object')}, omitted "
                f"{d.get('view2_omitted_on_object')}, score at the object "
                f"{d.get('score_at_object')}, peak {d.get('score_peak')}",
                flush=True,
            )
            print(
                f"    {d.get('alignments_tried')} alignments tried, "
                f"{d.get('alignments_on_object')} on the object's view-2 candidates; in place "
                f"{d.get('in_place')}; best intensity alignment on the object: "
                f"{d.get('best_on_object')}",
                flush=True,
            )
            for t in d.get("on_object", []):
                print(f"      {t}", flush=True)
    causes: dict[str, int] = {}
    for d in found:
        causes[d["cause"]] = causes.get(d["cause"], 0) + 1
    print(f"{len(found)} misses with no match in view 2: " + ", ".join(
        f"{k} {v}" for k, v in sorted(causes.items(), key=lambda kv: -kv[1])))  # fmt: skip
    atomic_write_text(out_dir / "misses.json", json.dumps(found, indent=1, default=float))
    print(f"wrote {out_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
