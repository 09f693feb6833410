"""Benchmark of the ToF stage on simulated scene families: recall, false positives, errors, time.

    python tools/bench_tof.py --fit          # thresholds on the fit seeds of every family, then
                                             # the test seeds and the leave-one-family-out rows
    python tools/bench_tof.py --quick --fit --fit-mode physics   # what thresholds.yaml holds
    python tools/bench_tof.py                # test seeds with configs/tof/thresholds.yaml
    python tools/bench_tof.py --quick        # 4 fit + 4 test seeds per family
    python tools/bench_tof.py --no-timing --train-classifier   # the learned gate of
                                             # thresholds.yaml (section classify), regenerated

Scene families (``configs/tof/families.yaml``, :data:`torchrecon.sim.tof.FAMILIES`): ``edge``,
``dark``, ``textured``, ``clutter``, ``plastic``, ``multipath``, and ``classic`` (the former
generator, :func:`~torchrecon.sim.tof.random_scene`, whose held-out seeds 3000+ are the "current
scenes"). Each family has fit seeds and test seeds. Rendered pairs are cached (``--cache``).

Every pair runs once through the pipeline with the checks open (every threshold -inf): the six
scores, the match and the grasp cylinder of every candidate are recorded, so any thresholds are
applied afterwards exactly as the pipeline applies them (a candidate is transparent when it is
matched and passes all six checks, or the learned gate, and is not refused by the tests after
the gate and its cylinder fit, the ``reconstruct`` settings of ``--thresholds``, which the open
run applies and records; the twist's upper bound is tested as ``checks.twist_max_about_normal``
of ``--thresholds`` says, the open run recording the value it is tested on). Rows:

- ``file``: the thresholds of ``--thresholds`` (the pipeline's), with the times of a separate run;
- ``physics``: :func:`~torchrecon.tof.checks.physical_thresholds` (no fit: every family unseen);
- ``seen``: thresholds fitted on the fit seeds of all families, applied to their test
  seeds (other scenes of families the fit saw);
- ``leave-one-family-out``: for each family, thresholds fitted on the fit seeds of the *other*
  families only, applied to the left-out family's test seeds (a family the fit never saw).
- ``gate seen`` / ``gate unseen``: the learned gate (:mod:`torchrecon.tof.classify`, with the
  physical ``offset`` and ``between`` thresholds, the twist's bound tested as the file's
  ``checks.twist_max_about_normal`` says, and ``twist_ok`` taken as the file's
  ``classify.twist_ok_about_normal`` says) trained on every family's fit seeds, or, per
  family, on the other families' (and classic's) fit seeds only (leave-one-family-out).

Per row: recall of transparent instances (found = one of its candidates classified
transparent; ``in5cm`` and its recall: found with the reported grasp cylinder's centre within 5 cm
of the object's, the issue's definition), false positives (opaque objects, dark patches, background candidates classified
transparent -- ``bgFP`` all of them, ``far`` those with no object within 5 cm in view 1 -- and
their share of the candidates), median centroid and height errors of the grasp
cylinder, and time per pair (a separate run of the pipeline with the thresholds file, so that only
accepted candidates are reconstructed).

Threshold procedure (``fit_thresholds``, documented in docs/tof.md): positives are, per
transparent instance, its largest candidate when its match in view 2 lies on the same object;
negatives are every candidate of an opaque instance and every background candidate. A candidate
is accepted when all six scores exceed their thresholds, so the thresholds are fitted jointly:
starting from the most permissive values, coordinate descent (3 passes over the six checks, in
24 check orders, keeping the best) sets each threshold to the value minimising ``missed
positives + 10 x accepted negatives`` of the whole cascade, among equally good values the
highest. The twist's upper bound (60 degrees, a mismatch) is fixed, not fitted.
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

from torchrecon.eval.detection import instance_records  # noqa: E402
from torchrecon.geometry.transforms import se3_inverse, transform_points  # noqa: E402
from torchrecon.sim.tof import family_scene, random_scene, robot_views  # noqa: E402
from torchrecon.tof.checks import (  # noqa: E402
    CHECK_NAMES,
    CheckThresholds,
    physical_thresholds,
    plane_normal,
)
from torchrecon.tof.classify import (  # noqa: E402
    FEATURE_NAMES,
    CandidateClassifier,
    ClassifierParams,
    candidate_features,
    gate_accepts,
    train_classifier,
)
from torchrecon.tof.pipeline import (  # noqa: E402
    STAGES,
    ToFConfig,
    claimed_twice,
    detect,
    load_config,
    table_edge_fraction,
)
from torchrecon.tof.table import fit_table  # noqa: E402

OPAQUE_KINDS = ("cup", "thermos", "box")
# the "transparent found (within 5 cm)": the reported grasp cylinder's centre at most this
# far from the object's (the ``in5cm`` column and ``found_near`` / ``recall_near``)
FIND_RADIUS_M = 0.05


# ---------------------------------------------------------------------------------- scenes
def scene_specs(doc: dict, split: str, quick: bool) -> list[dict]:
    """``[{family, seed, table, tf, noise_seed}]`` of one split (``fit`` or ``test``)."""
    key = f"quick_{split}_seeds" if quick else f"{split}_seeds"
    out = []
    for fam in doc["families"]:
        for seed in range(*doc[key]):
            out.append({"family": fam, "seed": seed, "noise_seed": seed + doc["noise_seed_offset"]})
    c = doc.get("classic")
    if c:
        for i, seed in enumerate(range(*c[key])):
            out.append(
                {
                    "family": "classic",
                    "seed": seed,
                    "table": ("bright", "dark")[i % 2],
                    "tf": c[f"transparent_fraction_{split}"],
                    "noise_seed": seed + c[f"noise_seed_offset_{split}"],
                }
            )
    return out


def make_scene(spec: dict):
    if spec["family"] == "classic":
        return random_scene(spec["seed"], table=spec["table"], transparent_fraction=spec["tf"])
    return family_scene(spec["family"], spec["seed"])


def render(spec: dict, cache: Path | None):
    """The scene, its two frames, the pose and the view-1/2 object-id maps (cached)."""
    scene, views = make_scene(spec)
    path = None
    if cache is not None:
        path = cache / f"{spec['family']}_{spec['seed']}_{spec['noise_seed']}.pt"
        if path.is_file():
            return (scene, *torch.load(path, weights_only=False))
    T1, T2 = robot_views(**views)
    f1, f2, P, g1, g2 = scene.render_pair(T1, T2, seed=spec["noise_seed"])
    item = (f1, f2, P, T1, g1.object_id, g2.object_id)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        os.close(fd)
        torch.save(item, tmp)
        os.replace(tmp, path)
    return (scene, *item)


# ---------------------------------------------------------------------------------- recording
def _tilt_and_spread(points: torch.Tensor, table, mask: torch.Tensor) -> dict:
    """``{"tilt_deg", "height_spread_m"}`` of the points ``points (H, W, 3)`` under ``mask``."""
    p = points[mask].double()
    p = p[torch.isfinite(p).all(-1)]
    h = table.height[mask]
    h = h[torch.isfinite(h)]
    if p.shape[0] < 3 or h.numel() < 3:
        return {"tilt_deg": None, "height_spread_m": None}
    n = plane_normal(p)
    c = float((n * table.normal.double()).sum().abs().clamp(max=1.0))
    q = torch.quantile(h.double(), torch.tensor([0.1, 0.9], dtype=torch.float64))
    return {"tilt_deg": math.degrees(math.acos(c)), "height_spread_m": float(q[1] - q[0])}


def _median_height(height: torch.Tensor, mask: torch.Tensor) -> float | None:
    """The median of ``height (H, W)`` over ``mask (H, W)``'s finite values (None if none)."""
    h = height[mask]
    h = h[torch.isfinite(h)]
    return float(h.median()) if h.numel() else None


def _share_above(height: torch.Tensor, mask: torch.Tensor, above: float) -> float | None:
    """The share of ``height (H, W)``'s finite values under ``mask`` above ``above`` (None if
    none)."""
    h = height[mask]
    h = h[torch.isfinite(h)]
    return float((h > above).double().mean()) if h.numel() else None


def record_scene(spec: dict, cfg_open: ToFConfig, cache: Path | None) -> dict:
    """Run the pipeline with the checks open and record every candidate."""
    scene, f1, f2, P, T1, id1, id2 = render(spec, cache)
    # the refusal of a second solid on one view-2 candidate depends on which candidates the
    # thresholds and the gate accept: the open run leaves it out, and it is applied to the
    # accepted candidates when evaluating (``claimed``)
    rp_open = replace(cfg_open.reconstruct, one_solid_per_view2_region=False)
    res = detect(f1, f2, P, replace(cfg_open, reconstruct=rp_open))
    dets = res.detections
    recs, background = instance_records(
        [d.region for d in dets],
        [d.verdict for d in dets],
        [d.stage for d in dets],
        STAGES,
        id1,
        scene.objects,
    )
    owner = {j: r for r in recs for j in r.candidates}
    # the distance of each candidate to the nearest object in view 1 (m, at the candidate's
    # median depth): a background candidate with no object within 5 cm is the issue's "detection
    # with no object within 5 cm"
    from scipy import ndimage

    objs = (id1 >= 0) & (id1 < len(scene.objects))
    dist_px = (
        ndimage.distance_transform_edt(~objs.cpu().numpy())
        if bool(objs.any())
        else np.full(tuple(id1.shape), np.inf)
    )
    fx = float(f1.K[0, 0])
    T_cam_world = se3_inverse(T1)
    # view 1's table as the pipeline fits it (the same seed): the heights of each region's points
    table1 = fit_table(f1, cfg_open.table, "view 1")
    valid1 = f1.valid
    cands = []
    for j, d in enumerate(dets):
        r = owner.get(j)
        correct = False
        if r is not None and d.match is not None and d.match.status == "matched":
            # the target candidate, or the region aligned in view 2's image (no candidate)
            m2 = (
                res.segmentation2.candidates[d.match.target].mask
                if d.match.target is not None
                else d.match.mask2
            )
            correct = int((m2 & (id2 == r.object_index)).sum()) >= 0.3 * int(m2.sum())
        c = {
            "stage": d.stage,
            "status": None if d.match is None else d.match.status,
            "reason": None if d.match is None else d.match.reason,
            "centroid_uv": [float(x) for x in d.centroid_uv],
            "area": int(d.region.sum()),
            "in_place": None if d.match is None else list(d.match.in_place),
            "instance": None if r is None else recs.index(r),
            "object_gap_m": float(
                dist_px[d.region.cpu().numpy()].min()
                * float(torch.nan_to_num(f1.depth[d.region], nan=1.0).median())
                / fx
            )
            if bool(d.region.any())
            else None,
            "label": "background" if r is None else ("transparent" if r.transparent else "opaque"),
            "primary": r is not None and r.best_candidate == j,
            "correct_match": correct,
            "verdict": d.verdict,
            "scores": {n: d.scores_per_check[n].score for n in CHECK_NAMES}
            if d.scores_per_check
            else None,
            # the value the twist's upper bound is tested on (the rotation about the table's
            # normal with checks.twist_max_about_normal, else the twist itself)
            "twist_bound": d.scores_per_check["twist"].bound_score if d.scores_per_check else None,
            "centroid_error": None,
            "height_error": None,
            # the grasp cylinder's radius and height (m) and its base (view 1, m), when one was
            # fitted, and the view-2 candidate the match landed on (None: none, or view 2's image)
            "cylinder": [float(d.cylinder.radius), float(d.cylinder.height)]
            if d.cylinder is not None
            else None,
            # the share of the shadow pixels (both views) the cylinder disagrees with
            "cylinder_fit_error": float(d.cylinder.fit_error) if d.cylinder is not None else None,
            # the share of its own place in view 2 (away from the match) that stays dark
            "dark_in_place": d.dark_in_place if math.isfinite(d.dark_in_place) else None,
            "static_share": d.static_share if math.isfinite(d.static_share) else None,
            "static_height": d.static_height if math.isfinite(d.static_height) else None,
            # the median table albedo of the region over the table's around it (with
            # reconstruct.max_albedo_ratio on; torchrecon.tof.albedo)
            "albedo_ratio": d.albedo_ratio if math.isfinite(d.albedo_ratio) else None,
            "cylinder_base": [float(x) for x in d.cylinder.base.detach().cpu()]
            if d.cylinder is not None
            else None,
            "cylinder_axis": [float(x) for x in d.cylinder.axis.detach().cpu()]
            if d.cylinder is not None
            else None,
            # the lowest height (m) of the solid fitted (0: standing; above: a lifted solid,
            # reconstruct.lift_solid)
            "cylinder_bottom": float(d.cylinder.bottom) if d.cylinder is not None else None,
            "target": None if d.match is None else d.match.target,
            # the distance (m) between the rays of the region's centroid and of its image in
            # view 2 under the match (None: not matched, or no table)
            "centroid_gap_m": d.match.centroid_gap
            if d.match is not None and math.isfinite(d.match.centroid_gap)
            else None,
            # the median height (m) of the region's points above view 1's table, their count,
            # and the share of its outline on the table's edge
            "median_height_m": _median_height(table1.height, d.region & valid1),
            "n_valid": int((d.region & valid1).sum()),
            # the share of them above table.object_height (an object's own surface)
            "share_above": _share_above(
                table1.height, d.region & valid1, cfg_open.table.object_height
            ),
            "edge_fraction": table_edge_fraction(d.region, table1.beyond),
            # the tilt (degrees) of the least-squares plane of the region's points from view 1's
            # table plane, and the spread (m) of their heights above it (10th to 90th pct)
            **_tilt_and_spread(f1.points, table1, d.region & valid1),
            "features": None,
            # the pipeline's tests after the cylinder fit (reconstruction settings, not
            # thresholds of the checks): the centroid rays meet above the cylinder's top, or
            # a region the frame cuts needs the widest cylinder; the reason, or None
            "above_top_m": d.centroid_above_top if math.isfinite(d.centroid_above_top) else None,
            "refused_after_fit": d.match.reason
            if d.match is not None and d.match.status == "matched" and d.verdict == "no_match"
            else None,
        }
        if d.scores_per_check and d.match is not None:
            cand = res.segmentation1.candidates[j]
            c["features"] = candidate_features(
                c["scores"],
                d.match.ecc,
                int(d.match.uv1.shape[0]),
                cand.area,
                cand.mean_ratio,
                cand.solidity,
                cand.valid_fraction,
                cfg_open.checks.twist_max,
            )
        if r is not None and r.transparent and d.cylinder is not None:
            obj = scene.objects[r.object_index]
            gt = transform_points(T_cam_world, torch.tensor([obj.centroid], dtype=T1.dtype))[0]
            c["centroid_error"] = float((d.cylinder.center.cpu().double() - gt.double()).norm())
            c["height_error"] = abs(d.cylinder.height - obj.height)
        cands.append(c)
    omitted = res.segmentation1.omitted
    inst = []
    for r in recs:
        # the omission reasons of view-1 regions on the instance (why it has no candidate)
        own = id1 == r.object_index
        why = sorted(
            {
                c.omitted
                for c in omitted
                if int((c.mask & own).sum()) >= 0.3 * min(int(c.mask.sum()), int(own.sum()))
            }
        )
        inst.append(
            {"kind": r.kind, "transparent": r.transparent, "stage": r.stage, "omitted": why}
        )
    return {
        **spec,
        "instances": inst,
        "candidates": cands,
        "n_candidates": len(dets),
        # the pipeline's refusal of a second solid on one view-2 candidate (applied to the
        # accepted candidates when evaluating, as the pipeline applies it after the gate)
        "one_solid": bool(cfg_open.reconstruct.one_solid_per_view2_region),
        "background": len(background),
    }


Gate = tuple[CandidateClassifier, ClassifierParams] | None


def open_config(cfg: ToFConfig) -> ToFConfig:
    """``cfg`` with every check open (thresholds -inf, no gate), as the recording runs it; the
    twist bound's settings are kept (the open run fits cylinders to what passes them)."""
    return replace(
        cfg,
        checks=CheckThresholds(
            **{n: -math.inf for n in CHECK_NAMES},
            twist_max=cfg.checks.twist_max,
            twist_max_about_normal=cfg.checks.twist_max_about_normal,
        ),
        classify=ClassifierParams(),
    )


TWIST_OK = FEATURE_NAMES.index("twist_ok")


def gate_features(c: dict, twist_ok_about_normal: bool, twist_max: float = 60.0) -> list[float]:
    """A recorded candidate's gate features, ``twist_ok`` taken on the value the twist's bound
    is tested on (``twist_bound``, the turn about the table's normal) when
    ``twist_ok_about_normal`` says so (``classify.twist_ok_about_normal``), as the pipeline."""
    f = list(c["features"])
    b = c.get("twist_bound")
    if twist_ok_about_normal and b is not None and math.isfinite(b):
        f[TWIST_OK] = float(b < twist_max)
    return f


def probability(c: dict, gate: Gate) -> float:
    """The gate's probability of a recorded candidate (NaN without features)."""
    if gate is None or c.get("features") is None:
        return math.nan
    x = torch.tensor([gate_features(c, gate[1].twist_ok_about_normal)], dtype=torch.float64)
    return float(gate[0].probability(x)[0])


def twist_bound(c: dict, th: CheckThresholds) -> float:
    """The value of a recorded candidate that ``th.twist_max`` is tested on: the rotation about
    the table's normal with ``twist_max_about_normal`` (recorded by an open run with it on),
    else the twist."""
    b = c.get("twist_bound")
    if th.twist_max_about_normal and b is not None and math.isfinite(b):
        return b
    return c["scores"]["twist"]


def accepted(c: dict, th: CheckThresholds, gate: Gate = None) -> bool:
    """What the pipeline with thresholds ``th`` (and the learned gate ``gate``, when given)
    concludes for a recorded candidate."""
    if c["scores"] is None or c.get("refused_after_fit"):
        return False
    if gate is not None:
        s = c["scores"]
        return c.get("features") is not None and gate_accepts(
            probability(c, gate),
            s["offset"] > th.offset,
            s["between"] > th.between,
            twist_bound(c, th),
            gate[1],
            th.twist_max,
        )
    for n in CHECK_NAMES:
        s = c["scores"][n]
        if not (s > getattr(th, n)):
            return False
    return twist_bound(c, th) < th.twist_max


def claimed(sc: dict, acc: list[bool], gate: Gate = None) -> set[int]:
    """The candidates of a recorded scene, accepted as ``acc`` says, that the pipeline's
    ``reconstruct.one_solid_per_view2_region`` refuses (none when the recording ran without)."""
    if not sc.get("one_solid"):
        return set()
    idx = [j for j, a in enumerate(acc) if a]
    cs = [sc["candidates"][j] for j in idx]

    def prob(c):
        p = probability(c, gate)
        return p if math.isfinite(p) else 0.0

    def vec(v):
        return None if v is None else torch.tensor(v, dtype=torch.float64)

    out = claimed_twice(
        [c.get("target") for c in cs],
        [vec(c.get("cylinder_base")) for c in cs],
        [vec(c.get("cylinder_axis")) for c in cs],
        [c["cylinder"][0] if c.get("cylinder") else 0.0 for c in cs],
        [(prob(c), float(c["area"])) for c in cs],
    )
    return {idx[k] for k in out}


def accepted_in(sc: dict, th: CheckThresholds, gate: Gate = None) -> list[bool]:
    """:func:`accepted` for every candidate of a recorded scene, the pipeline's refusals that
    depend on the other accepted candidates (:func:`claimed`) applied."""
    acc = [accepted(c, th, gate) for c in sc["candidates"]]
    for j in claimed(sc, acc, gate):
        acc[j] = False
    return acc


def evaluate(scenes: list[dict], th: CheckThresholds, gate: Gate = None) -> dict:
    """Recall, false positives and errors of recorded scenes under thresholds ``th`` (and the
    learned gate, when given)."""
    n_t = found = found_near = 0
    fp = {"opaque": 0, "patch": 0, "background": 0, "background_far": 0}
    n_o = {"opaque": 0, "patch": 0}
    cent, hgt = [], []
    per_kind: dict[str, list[int]] = {}
    n_cand = 0
    for sc in scenes:
        n_cand += sc["n_candidates"]
        acc = accepted_in(sc, th, gate)
        for i, inst in enumerate(sc["instances"]):
            mine = [(c, a) for c, a in zip(sc["candidates"], acc) if c["instance"] == i]
            hit = any(a for _, a in mine)
            pk = per_kind.setdefault(inst["kind"], [0, 0])
            pk[0] += hit
            pk[1] += 1
            if inst["transparent"]:
                n_t += 1
                found += hit
                if hit:
                    errs = [c for c, a in mine if a and c["centroid_error"] is not None]
                    if errs:
                        # the candidate the pipeline reports for the object: its largest accepted
                        best = next((c for c in errs if c["primary"]), errs[0])
                        cent.append(best["centroid_error"])
                        hgt.append(best["height_error"])
                        # the "found (within 5 cm)": the reported cylinder's centre
                        # within FIND_RADIUS_M of the object's; a find with no cylinder has no
                        # place and does not count here
                        found_near += best["centroid_error"] <= FIND_RADIUS_M
            else:
                k = "patch" if inst["kind"] == "patch" else "opaque"
                n_o[k] += 1
                fp[k] += hit
        fp["background"] += sum(
            a for c, a in zip(sc["candidates"], acc) if c["label"] == "background"
        )
        fp["background_far"] += sum(
            a
            for c, a in zip(sc["candidates"], acc)
            if c["label"] == "background"
            and (c.get("object_gap_m") is None or c["object_gap_m"] >= 0.05)
        )

    def med(v):
        return statistics.median(v) if v else math.nan

    return {
        "scenes": len(scenes),
        "transparent": n_t,
        "found": found,
        "recall": found / n_t if n_t else math.nan,
        "found_near": found_near,
        "recall_near": found_near / n_t if n_t else math.nan,
        "opaque": n_o["opaque"],
        "patches": n_o["patch"],
        "fp": fp,
        "candidates": n_cand,
        "fp_share": (fp["opaque"] + fp["background"]) / n_cand if n_cand else 0.0,
        "centroid_median_m": med(cent),
        "centroid_p90_m": float(np.quantile(cent, 0.9)) if cent else math.nan,
        "height_median_m": med(hgt),
        "per_kind": per_kind,
    }


def _after_fit(c: dict) -> str:
    """The bucket of a candidate refused after its cylinder fit."""
    why = c["refused_after_fit"]
    if "above the top" in why:
        return "centroid above the cylinder"
    if "away from its edge" in why:
        return "raised, away from the table's edge"
    if "table's edge" in why:
        return "table's edge, widest cylinder"
    if "lowest height" in why:
        return "framed, lowest cylinder"
    if "view 2 sees apart" in why:
        return "part, widest cylinder"
    if "stays dark" in why:
        return "own place stays dark"
    if "same table point in both views" in why:
        return "static dark, on the table"
    return "framed, widest cylinder"


def _loss(c: dict, th: CheckThresholds, gate: Gate = None) -> tuple[int, str]:
    """How far a recorded candidate got under ``th``: ``(rank, where it was lost)``."""
    if c["scores"] is None:
        if c["status"] == "left_view":
            return 1, "left view 2"
        if c["status"] == "in_place":
            return 1, "seen in place in view 2"
        if c["status"] == "no_match" and "above the table" in (c["reason"] or ""):
            return 0, "raised above the table"
        return 1, "no match in view 2"
    rank = 2 + bool(c["correct_match"])
    if gate is not None:
        if accepted(c, th, gate):
            return 99, "found"
        wm = "" if c["correct_match"] else " (wrong match)"
        s = c["scores"]
        for k, n in enumerate(("offset", "between")):
            if not s[n] > getattr(th, n):
                return rank + k, n + wm
        if not twist_bound(c, th) < th.twist_max:
            return rank + 2, "twist > max" + wm
        if c.get("refused_after_fit") and probability(c, gate) >= gate[1].min_probability:
            return rank + 4, _after_fit(c) + wm
        return rank + 3, f"classifier (p {probability(c, gate):.2f})" + wm
    for k, n in enumerate(CHECK_NAMES):
        if not (c["scores"][n] > getattr(th, n)):
            return rank + k, n if c["correct_match"] else f"{n} (wrong match)"
    if not twist_bound(c, th) < th.twist_max:
        return rank + len(CHECK_NAMES), "twist > max"
    if c.get("refused_after_fit"):
        return rank + len(CHECK_NAMES) + 1, _after_fit(c)
    return 99, "found"


def miss_reasons(scenes: list[dict], th: CheckThresholds, gate: Gate = None) -> dict[str, int]:
    """Where each transparent instance not found under ``th`` was lost (its furthest candidate):
    never segmented (or omitted, with the reason), raised above the table, no match in view 2,
    left view 2, or the first check it failed (``(wrong match)``: matched to another region)."""
    out: dict[str, int] = {}
    for sc in scenes:
        two = claimed(sc, [accepted(c, th, gate) for c in sc["candidates"]], gate)
        for i, inst in enumerate(sc["instances"]):
            if not inst["transparent"]:
                continue
            mine = [c for c in sc["candidates"] if c["instance"] == i]
            if not mine:
                why = (
                    "omitted: " + "/".join(inst["omitted"])
                    if inst.get("omitted")
                    else "never segmented"
                )
            else:
                losses = [
                    (98, "the same solid as a better detection") if j in two else _loss(c, th, gate)
                    for j, c in enumerate(sc["candidates"])
                    if c["instance"] == i
                ]
                rank, why = max(losses, key=lambda x: x[0])
                if rank == 99:
                    continue
            out[why] = out.get(why, 0) + 1
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def classifier_data(
    scenes: list[dict], twist_ok_about_normal: bool = False
) -> tuple[torch.Tensor, torch.Tensor]:
    """``x (N, F)``, ``y (N,)`` of recorded scenes: positives are, per transparent instance, its
    largest candidate when matched to the same object in view 2; negatives every matched
    candidate of an opaque instance and every matched background candidate (features as
    :func:`gate_features`)."""
    x, y = [], []
    for sc in scenes:
        for c in sc["candidates"]:
            if c.get("features") is None:
                continue
            if c["label"] == "transparent" and c["primary"] and c["correct_match"]:
                x.append(gate_features(c, twist_ok_about_normal))
                y.append(1.0)
            elif c["label"] in ("opaque", "background"):
                x.append(gate_features(c, twist_ok_about_normal))
                y.append(0.0)
    return torch.tensor(x, dtype=torch.float64).reshape(-1, len(FEATURE_NAMES)), torch.tensor(
        y, dtype=torch.float64
    )


CLASSIFIER_FIT = {"weight_negative": 10.0, "l2": 0.01, "seed": 0}


def gate_from_records(
    scenes: list[dict], min_probability: float, twist_ok_about_normal: bool = False
) -> tuple[Gate, dict]:
    """The learned gate trained on recorded scenes (:data:`CLASSIFIER_FIT`) and its record;
    ``twist_ok_about_normal``: the feature ``twist_ok`` on the turn about the table's normal."""
    x, y = classifier_data(scenes, twist_ok_about_normal)
    clf = train_classifier(x, y, **CLASSIFIER_FIT)
    info = {
        **CLASSIFIER_FIT,
        "n_positive": int((y > 0.5).sum()),
        "n_negative": int((y < 0.5).sum()),
    }
    params = replace(clf.to_params(min_probability), twist_ok_about_normal=twist_ok_about_normal)
    return (clf, params), info


def fit_from_records(scenes: list[dict], **kw) -> tuple[CheckThresholds, dict]:
    """:func:`fit_thresholds` on recorded scenes."""
    return fit_thresholds(
        [{"cand_scores": [c for c in sc["candidates"] if c["scores"]]} for sc in scenes], **kw
    )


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


# ---------------------------------------------------------------------------------- timing
def time_scenes(specs: list[dict], cfg: ToFConfig, cache: Path | None) -> dict[str, list[float]]:
    """Seconds per pair of :func:`detect` with ``cfg``, per family."""
    out: dict[str, list[float]] = {}
    for spec in specs:
        _, f1, f2, P, _, _, _ = render(spec, cache)
        t0, c0 = time.perf_counter(), time.process_time()
        detect(f1, f2, P, cfg)
        out.setdefault(spec["family"], []).append(time.perf_counter() - t0)
        out.setdefault(f"cpu:{spec['family']}", []).append(time.process_time() - c0)
    return out


# ---------------------------------------------------------------------------------- printing
def _cm(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{100 * x:.2f}"


def row(name: str, e: dict, times: list[float] | None = None) -> str:
    t = (
        f"{statistics.median(times):5.2f} {float(np.quantile(times, 0.9)):5.2f}"
        if times
        else "    -     -"
    )
    return (
        f"{name:<22} {e['scenes']:>4} {e['found']:>4}/{e['transparent']:<4} "
        f"{100 * e['recall']:6.1f}% {e['found_near']:>4} {100 * e['recall_near']:6.1f}% "
        f"{e['fp']['opaque']:>3}/{e['opaque']:<3} "
        f"{e['fp']['patch']:>3}/{e['patches']:<3} {e['fp']['background']:>4} "
        f"{e['fp']['background_far']:>4} "
        f"{e['candidates']:>5} {100 * e['fp_share']:5.1f}% {_cm(e['centroid_median_m']):>6} "
        f"{_cm(e['height_median_m']):>6}  {t}"
    )


HEADER = (
    f"{'row':<22} {'scn':>4} {'found/transp':>9}  {'recall':>6} {'in5cm':>4} {'recall':>6} "
    f"{'opq FP':>7} {'patch FP':>7} "
    f"{'bgFP':>4} {'far':>4} {'cands':>5} {'FP%':>6} {'cent':>6} {'hgt':>6}  {'t_med':>5} {'t_p90':>5}"
)


def write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--families", default=str(ROOT / "configs/tof/families.yaml"))
    ap.add_argument("--thresholds", default=str(ROOT / "configs/tof/thresholds.yaml"))
    ap.add_argument("--fit", action="store_true", help="write thresholds fitted on all fit seeds")
    ap.add_argument(
        "--fit-mode",
        choices=("fit", "physics", "max"),
        default="fit",
        help="what --fit writes: the fitted thresholds, the physical ones, or the larger of both",
    )
    ap.add_argument(
        "--train-classifier",
        action="store_true",
        help="write the learned gate trained on every family's fit seeds into --thresholds",
    )
    ap.add_argument(
        "--min-probability",
        type=float,
        default=0.3,
        help="the learned gate's lowest probability called transparent (--train-classifier and "
        "the gate rows)",
    )
    ap.add_argument("--quick", action="store_true", help="4 fit + 4 test seeds per family")
    ap.add_argument("--only", default="", help="comma-separated families (default: all)")
    ap.add_argument(
        "--test-seeds",
        type=int,
        nargs=2,
        metavar=("START", "STOP"),
        help="test seeds range(START, STOP) of every family instead of the file's (fresh seeds)",
    )
    ap.add_argument(
        "--fit-seeds",
        type=int,
        nargs=2,
        metavar=("START", "STOP"),
        help="fit seeds range(START, STOP) of every family instead of the file's (classic: "
        "1000 + START .. 1000 + STOP)",
    )
    ap.add_argument(
        "--classic-test-seeds",
        type=int,
        nargs=2,
        metavar=("START", "STOP"),
        help="test seeds of the classic family instead of the file's",
    )
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--no-timing", action="store_true", help="skip the timed run")
    ap.add_argument("--cache", default=str(ROOT / "bench_out/tof_cache"), help="'' for none")
    ap.add_argument("--out", default=str(ROOT / "bench_out/bench_tof.json"))
    args = ap.parse_args(argv)
    if not 0.0 <= args.min_probability <= 1.0:
        ap.error(f"--min-probability: expected a number in [0, 1], found {args.min_probability}")
    torch.set_num_threads(args.threads)
    doc = yaml.safe_load(Path(args.families).read_text())
    split_key = "quick_test_seeds" if args.quick else "test_seeds"
    if args.test_seeds:
        doc[split_key] = list(args.test_seeds)
    if args.fit_seeds:
        fit_key = "quick_fit_seeds" if args.quick else "fit_seeds"
        doc[fit_key] = list(args.fit_seeds)
        if doc.get("classic"):
            doc["classic"][fit_key] = [1000 + args.fit_seeds[0], 1000 + args.fit_seeds[1]]
    if args.classic_test_seeds and doc.get("classic"):
        doc["classic"][split_key] = list(args.classic_test_seeds)
    if args.only:
        keep = args.only.split(",")
        doc["families"] = [f for f in doc["families"] if f in keep]
        if "classic" not in keep:
            doc.pop("classic", None)
    cache = Path(args.cache) if args.cache else None
    th_path = Path(args.thresholds)
    base = load_config(th_path) if th_path.is_file() else ToFConfig()
    cfg_open = open_config(base)
    fit_specs = scene_specs(doc, "fit", args.quick)
    test_specs = scene_specs(doc, "test", args.quick)
    recorded = {}
    for split, specs in (("fit", fit_specs), ("test", test_specs)):
        print(f"recording {len(specs)} {split} pairs (checks open) ...", flush=True)
        recorded[split] = []
        for k, spec in enumerate(specs):
            recorded[split].append(record_scene(spec, cfg_open, cache))
            if (k + 1) % 12 == 0:
                print(f"  {k + 1}/{len(specs)}", flush=True)
    fams = sorted({s["family"] for s in test_specs}, key=lambda f: (f == "classic", f))
    th_all, fit_report = fit_from_records(recorded["fit"])
    if args.fit:
        th_write = th_all
        if args.fit_mode == "physics":
            th_write = physical_thresholds()
        elif args.fit_mode == "max":
            ph = physical_thresholds()
            th_write = replace(
                th_all, **{n: max(getattr(th_all, n), getattr(ph, n)) for n in CHECK_NAMES}
            )
        base = replace(base, checks=th_write)
        base.info = {
            "mode": args.fit_mode,
            "checks": {
                "physics": "torchrecon.tof.checks.physical_thresholds(): from the noise of an "
                "opaque surface, not fitted (docs/tof.md, Thresholds); the fit below is reported "
                "for comparison only",
                "fit": "the fitted thresholds below",
                "max": "per check the larger of the fitted and the physical threshold",
            }[args.fit_mode],
            "procedure": "tools/bench_tof.py --fit: coordinate descent over the six thresholds "
            "minimising missed positives + 10 x accepted negatives of the whole cascade on the "
            "fit seeds of every family of configs/tof/families.yaml (24 check orders); ties "
            "broken toward the highest threshold; positives are correctly matched transparent "
            "candidates; twist < 60 deg fixed",
            "fit_scenes": f"{Path(args.families).name}, fit seeds"
            + (" (quick)" if args.quick else ""),
            "fit": fit_report,
        }
    th_use = base.checks
    if args.train_classifier:
        # the learned gate, trained on the fit seeds of every family (classic included)
        gate_new, gate_info = gate_from_records(
            recorded["fit"], args.min_probability, base.classify.twist_ok_about_normal
        )
        base = replace(
            base,
            classify=replace(
                gate_new[1],
                info={
                    "procedure": "tools/bench_tof.py --train-classifier: logistic regression "
                    "(torchrecon.tof.classify.train_classifier) on the features of the matched "
                    "candidates of the fit seeds of every family of configs/tof/families.yaml "
                    "and classic; positives: per transparent instance its largest candidate "
                    "matched to the same object; negatives: every matched opaque and background "
                    "candidate",
                    "fit_scenes": f"{Path(args.families).name}, fit seeds"
                    + (" (quick)" if args.quick else ""),
                    **gate_info,
                },
            ),
        )
    if args.fit or args.train_classifier:
        write_atomic(
            th_path,
            "# Written by tools/bench_tof.py --fit / --train-classifier (see docs/tof.md).\n"
            + yaml.safe_dump(base.to_dict(), sort_keys=False),
        )
        print(f"wrote {th_path}")
    gate_file: Gate = (
        (CandidateClassifier.from_params(base.classify), base.classify)
        if base.classify.enabled
        else None
    )
    cfg_use = base
    times = {} if args.no_timing else time_scenes(test_specs, cfg_use, cache)
    by_fam = {f: [s for s in recorded["test"] if s["family"] == f] for f in fams}
    result: dict = {"thresholds": cfg_use.to_dict()["checks"], "rows": {}}
    new = [s for s in recorded["test"] if s["family"] != "classic"]
    all_t = [
        t
        for f, v in times.items()
        if f not in ("classic", "cpu:classic") and not f.startswith("cpu:")
        for t in v
    ]
    print(f"\nthresholds of {th_path.name} (the pipeline's; timed), test seeds:")
    print(HEADER)
    for f in fams:
        e = evaluate(by_fam[f], th_use, gate_file)
        result["rows"][f"file:{f}"] = {**e, "times": times.get(f), "cpu": times.get(f"cpu:{f}")}
        print(row(f"file {f}", e, times.get(f)))
    e = evaluate(new, th_use, gate_file)
    result["rows"]["file:all_new"] = {**e, "times": all_t}
    print(row("file, all new families", e, all_t))
    print("\nthresholds fitted on every family's fit seeds (seen families, unseen seeds):")
    print(HEADER)
    for f in fams:
        e = evaluate(by_fam[f], th_all)
        result["rows"][f"seen:{f}"] = e
        print(row(f"seen {f}", e))
    e = evaluate(new, th_all)
    result["rows"]["seen:all_new"] = e
    print(row("seen, all new families", e))
    print("\nleave-one-family-out (thresholds fitted on the other families' fit seeds):")
    print(HEADER)
    lofo_all = []
    for f in fams:
        if f == "classic":
            continue
        th_f, _ = fit_from_records([s for s in recorded["fit"] if s["family"] != f])
        e = evaluate(by_fam[f], th_f)
        lofo_all.append((by_fam[f], th_f))
        result["rows"][f"lofo:{f}"] = {**e, "thresholds": th_f.to_dict()}
        print(row(f"unseen {f}", e, times.get(f)))
    if lofo_all:
        tot = {"found": 0, "found_near": 0, "transparent": 0, "fp_o": 0, "fp_b": 0, "cands": 0}
        for scs, th_f in lofo_all:
            e = evaluate(scs, th_f)
            tot["found"] += e["found"]
            tot["found_near"] += e["found_near"]
            tot["transparent"] += e["transparent"]
            tot["fp_o"] += e["fp"]["opaque"]
            tot["fp_b"] += e["fp"]["background"]
            tot["cands"] += e["candidates"]
        result["rows"]["lofo:total"] = tot
        print(
            f"unseen families, total: {tot['found']}/{tot['transparent']} = "
            f"{100 * tot['found'] / max(tot['transparent'], 1):.1f}% recall "
            f"({tot['found_near']} = {100 * tot['found_near'] / max(tot['transparent'], 1):.1f}% "
            f"within 5 cm), opaque FP {tot['fp_o']}, "
            f"background FP {tot['fp_b']} of {tot['cands']} candidates"
        )
    print(
        "\nlearned gate (physical thresholds for offset and between), trained on every "
        "family's fit seeds (seen families, unseen seeds):"
    )
    print(HEADER)
    gate_seen, _ = gate_from_records(
        recorded["fit"], args.min_probability, base.classify.twist_ok_about_normal
    )
    th_phys = physical_thresholds()
    # the gate rows test the twist's 60-degree bound as the pipeline does with the file's
    # checks (on the turn about the table's normal with checks.twist_max_about_normal); the
    # physics rows below keep physical_thresholds() as it is (the 3D twist)
    th_gate = replace(th_phys, twist_max_about_normal=th_use.twist_max_about_normal)
    for f in fams:
        e = evaluate(by_fam[f], th_gate, gate_seen)
        result["rows"][f"gate_seen:{f}"] = e
        print(row(f"gate seen {f}", e))
    e = evaluate(new, th_gate, gate_seen)
    result["rows"]["gate_seen:all_new"] = e
    print(row("gate seen, all new", e))
    print(
        "\nlearned gate, leave-one-family-out (trained on the fit seeds of the other families "
        "and classic):"
    )
    print(HEADER)
    tot = {
        "found": 0,
        "found_near": 0,
        "transparent": 0,
        "fp_o": 0,
        "fp_p": 0,
        "fp_b": 0,
        "cands": 0,
    }
    for f in fams:
        if f == "classic":
            continue
        gate_f, _ = gate_from_records(
            [s for s in recorded["fit"] if s["family"] != f],
            args.min_probability,
            base.classify.twist_ok_about_normal,
        )
        e = evaluate(by_fam[f], th_gate, gate_f)
        result["rows"][f"gate_lofo:{f}"] = e
        print(row(f"gate unseen {f}", e))
        tot["found"] += e["found"]
        tot["found_near"] += e["found_near"]
        tot["transparent"] += e["transparent"]
        tot["fp_o"] += e["fp"]["opaque"]
        tot["fp_p"] += e["fp"]["patch"]
        tot["fp_b"] += e["fp"]["background"]
        tot["cands"] += e["candidates"]
    if tot["transparent"]:
        result["rows"]["gate_lofo:total"] = tot
        print(
            f"gate, unseen families, total: {tot['found']}/{tot['transparent']} = "
            f"{100 * tot['found'] / tot['transparent']:.1f}% recall "
            f"({tot['found_near']} = {100 * tot['found_near'] / tot['transparent']:.1f}% "
            f"within 5 cm), opaque FP {tot['fp_o']}, "
            f"patch FP {tot['fp_p']}, background FP {tot['fp_b']} of {tot['cands']} candidates"
        )
    print("\nthresholds from the physics (no fit at all: every family is unseen):")
    print(HEADER)
    for f in fams:
        e = evaluate(by_fam[f], th_phys)
        result["rows"][f"physics:{f}"] = e
        print(row(f"physics {f}", e, times.get(f)))
    e = evaluate(new, th_phys)
    result["rows"]["physics:all_new"] = e
    print(row("physics, all new", e, all_t))
    kinds: dict[str, list[int]] = {}
    for f in fams:
        for k, (hit, n) in result["rows"][f"file:{f}"]["per_kind"].items():
            kk = kinds.setdefault(k, [0, 0])
            kk[0] += hit
            kk[1] += n
    print("\nper kind, test seeds (classified transparent / instances): " + ", ".join(
        f"{k} {v[0]}/{v[1]}" for k, v in sorted(kinds.items())))  # fmt: skip
    stages: dict[str, list[int]] = {}
    for s in recorded["test"]:
        for inst in s["instances"]:
            if inst["transparent"]:
                st = stages.setdefault(s["family"], [0] * len(STAGES))
                if inst["stage"] is not None:
                    for i in range(STAGES.index(inst["stage"]) + 1):
                        st[i] += 1
    print(
        "transparent instances surviving each stage (checks open: " + ", ".join(STAGES[:2]) + "):"
    )
    for f, st in stages.items():
        print(f"  {f:<10} segmented {st[0]}, matched {st[1]}")
    if times:
        print(
            f"\ntime per pair (s; wall, and CPU time of this process; {torch.get_num_threads()} "
            f"threads; load average {os.getloadavg()[0]:.1f}):"
        )
        print(f"  {'family':<10} {'wall med':>8} {'wall p90':>8} {'cpu med':>8} {'cpu p90':>8}")
        for f in [*fams, "all"]:
            w = [t for k, v in times.items() if not k.startswith("cpu:") for t in v]
            c = [t for k, v in times.items() if k.startswith("cpu:") for t in v]
            if f != "all":
                w, c = times.get(f, []), times.get(f"cpu:{f}", [])
            if w:
                print(
                    f"  {f:<10} {statistics.median(w):8.3f} {float(np.quantile(w, 0.9)):8.3f} "
                    f"{statistics.median(c):8.3f} {float(np.quantile(c, 0.9)):8.3f}"
                )
        allt = [t for k, v in times.items() if not k.startswith("cpu:") for t in v]
        print(
            f"all test pairs: median {statistics.median(allt):.3f} s, "
            f"90th pct {float(np.quantile(allt, 0.9)):.3f} s, max {max(allt):.3f} s (wall)"
        )
    print("\nwhere the transparent instances not found were lost (thresholds of the file):")
    misses_all: dict[str, int] = {}
    for f in fams:
        mr = miss_reasons(by_fam[f], th_use, gate_file)
        result["rows"][f"file:{f}"]["misses"] = mr
        for k, v in mr.items():
            misses_all[k] = misses_all.get(k, 0) + v
        print(f"  {f:<10} " + (", ".join(f"{k} {v}" for k, v in mr.items()) or "none"))
    print(f"  {'all':<10} " + ", ".join(f"{k} {v}" for k, v in misses_all.items()))
    fps = [
        (s["family"], s["seed"], c)
        for s in recorded["test"]
        for c, a in zip(s["candidates"], accepted_in(s, th_use, gate_file))
        if c["label"] != "transparent" and a
    ]
    if fps:
        print("false positives (thresholds of the file):")
        for fam, seed, c in fps:
            kind = c["label"]
            if c["instance"] is not None:
                sc = next(x for x in recorded["test"] if x["family"] == fam and x["seed"] == seed)
                kind = sc["instances"][c["instance"]]["kind"]
            u, v = c["centroid_uv"]
            gap = c.get("object_gap_m")
            near = "" if gap is None else f", {100 * gap:.1f} cm from the nearest object"
            print(
                f"  {fam} seed {seed}: {kind} at (u, v) = ({u:.0f}, {v:.0f}), {c['area']} px{near}"
            )
    result["per_kind"] = kinds
    result["load_average"] = os.getloadavg()
    result["records"] = recorded  # every candidate of every pair (scores, match, errors)
    write_atomic(Path(args.out), json.dumps(result, indent=1, default=float))
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
