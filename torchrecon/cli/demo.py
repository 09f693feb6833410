"""``torchrecon demo [--quick] [--report]``: the whole pipeline on the virtual lab, no hardware.

1. matting: a capture of a glass sphere under test images, then a compressive capture plan,
   its simulated photographs, the matte, and the sphere composited onto a background the
   capture never showed, against the virtual lab's own render of it;
2. surface: the two-surface reconstruction (PNC) of the sphere from a front and a back view,
   each with the monitor at two positions (four mattes), against the true surfaces and IOR;
3. full model: a glass bowl (a concavity no silhouette sees) on a turntable: the visual hull,
   the surface stage on front/back view pairs, the outer loop and a watertight mesh, against
   the true mesh;
4. ToF: a two-view time-of-flight scene of glasses, a cup and a dark patch, with detections
   against the simulator's ground truth.

One progress bar per stage; at the end one table of every stage's figures of merit against the
virtual lab's ground truth, the time, and (``--report``) the report's path and size. Everything
goes to ``--out`` (a temporary folder by default). Ctrl-C stops it, says what was kept, exits
with status 130.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from torchrecon.cli._args import positive_int

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_SCENE = ROOT / "configs" / "scenes" / "sphere.yaml"
SURFACE_SCENE = ROOT / "configs" / "scenes" / "sphere_2pos.yaml"
TOF_SCENE = ROOT / "configs" / "tof" / "example_scene.yaml"
# small enough to run the matting stage in well under a minute on 2 CPU cores
DEMO_SIZE = {
    "rig": {
        "camera": {"width": 160, "height": 120},
        "monitor": {"n_rows": 256, "n_cols": 256, "brightness": 0.9},
    }
}
# surface stage: camera pixels per side, photographs per matte, iteration scale
# photographs of the extra plans of the report's accuracy-against-images plot (with --report)
ACCURACY_COUNTS = (40, 80)
# full model: the bowl's turntable views, image size, grid, view pairs, pair stride, rounds
FULLMODEL_SCENE = ROOT / "configs" / "scenes" / "turntable_bowl.yaml"
FULLMODEL_QUICK = {"views": 24, "size": 64, "resolution": 48, "pairs": 1, "stride": 1, "rounds": 1}
FULLMODEL_FULL = {"views": 36, "size": 96, "resolution": 80, "pairs": 2, "stride": 1, "rounds": 2}
SURFACE_QUICK = {"size": 64, "images": 160, "scale": 0.5}
SURFACE_FULL = {"size": 96, "images": 320, "scale": 1.0}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="run the whole pipeline on the virtual lab and print its figures of merit",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--scene",
        type=Path,
        default=None,
        help=f"matting scene YAML (default {DEFAULT_SCENE.name})",
    )
    p.add_argument(
        "--out", type=Path, default=None, help="output folder (default: a temporary folder)"
    )
    p.add_argument(
        "--images",
        type=positive_int,
        default=120,
        help="photographs of the matting plan (default 120)",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="a smaller surface stage (64 x 64 px, 160 photographs per matte, half "
        "the optimiser iterations; the full demo: 96 x 96, 320, all)",
    )
    p.add_argument(
        "--stages",
        default="matting,surface,fullmodel,tof",
        help="comma-separated stages to run, of matting, surface, fullmodel, tof (default all)",
    )
    p.add_argument("--report", action="store_true", help="write report.html into --out")
    p.add_argument("--threads", type=positive_int, default=None, help="torch CPU threads")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output")
    p.set_defaults(func=run)


def _bar(desc: str, total: int, quiet: bool, unit: str = "step"):
    from tqdm import tqdm

    return tqdm(
        total=total, desc=f"{desc:8s}", unit=unit, disable=quiet, leave=True, file=sys.stderr
    )


# ------------------------------------------------------------------------------------- stages
def stage_matting(args, out: Path, rep, rows: list[dict], kept: list[str]) -> None:
    from torchrecon.capture import Capture
    from torchrecon.capture.rig import RigCalib
    from torchrecon.capture.simulate import simulate_capture
    from torchrecon.cli.patterns import write_plan_folder
    from torchrecon.errors import TorchreconError
    from torchrecon.eval.image import natural_background
    from torchrecon.eval.matting import composite_psnr, screen_point_error
    from torchrecon.fileio import write_image
    from torchrecon.matting.matte import extract_matte
    from torchrecon.matting.plan import make_plan
    from torchrecon.sim.scenes import load_scene

    scene_path = args.scene or DEFAULT_SCENE
    if not scene_path.is_file():
        raise TorchreconError(
            f"demo: expected a scene file at {scene_path}, found none (pass --scene)"
        )
    bar = _bar("matting", 5, args.quiet)
    scene = load_scene(scene_path, DEMO_SIZE)
    mon = scene.rig.monitor
    simulate_capture(
        scene, out / "capture", ["black", "white", "checker:32", "coords"], cameras=[0],
        monitor_positions=[0], angles=[0], progress=False,
    )  # fmt: skip
    kept.append(f"{out / 'capture'} (a capture under test images)")
    bar.update(1)
    cap = Capture.open(out / "capture")
    cam = cap.manifest.cameras[0]
    frames = [cap.frame(i) for i in range(len(cap))]
    plan = make_plan(mon.n_rows, mon.n_cols, args.images, regions=4, seed=0)
    write_plan_folder(RigCalib.from_virtual_rig(scene.rig), plan, out / "plan", progress=False)
    bar.update(1)
    simulate_capture(scene, out / "matting_capture", [str(out / "plan")], cameras=[0],
                     monitor_positions=[0], angles=[0], progress=False)  # fmt: skip
    kept.append(f"{out / 'matting_capture'} ({plan.n_images} photographs)")
    bar.update(1)
    t1 = time.perf_counter()
    matte = extract_matte(out / "matting_capture")
    t_matte = time.perf_counter() - t1
    matte.save(out / "matte.npz")
    kept.append(str(out / "matte.npz"))
    bar.update(1)
    trace = scene.trace()
    background = natural_background(mon.n_rows, mon.n_cols, seed=7)
    composite = matte.composite(background)
    reference = trace.render(background)
    write_image(out / "composite.png", composite, "png8")
    write_image(out / "reference.png", reference, "png8")
    inside = trace.object_mask > 0.5
    scores = composite_psnr(composite, reference, inside)
    valid = matte.valid & (trace.rho() > 0) & inside[..., None]
    err = screen_point_error(matte.screen_points(), trace.screen_points(), valid)
    s = matte.summary()
    bar.update(1)
    bar.close()
    print(
        f"demo: scene '{scene.name}', camera {cam.width}x{cam.height}, monitor {mon.n_cols}x{mon.n_rows}"
    )
    print(f"  1. matting: {plan.n_images} photographs (measurement cost {plan.measurement_cost:.3f}), "
          f"solved in {t_matte:.1f} s; {s['solved']} of {s['pixels']} pixels solved, "
          f"{s['invalid']} pixels flagged invalid (dark {s['dark']}, saturated {s['saturated']}, "
          f"residual {s['residual_flagged']})")  # fmt: skip
    print(
        f"     composite onto an unseen background: PSNR {scores['object']:.1f} dB inside the object, "
        f"{scores['all']:.1f} dB whole image; median screen-point error {err['median']:.3f} monitor px"
    )
    print(
        f"     -> {out / 'matte.npz'}, {out / 'composite.png'} (reference: {out / 'reference.png'})"
    )
    here = [
        {"stage": "matting", "figure": "composite PSNR inside the object (dB)",
         "value": scores["object"], "against": "virtual lab render"},
        {"stage": "matting", "figure": "composite PSNR whole image (dB)",
         "value": scores["all"], "against": "virtual lab render"},
        {"stage": "matting", "figure": "median screen-point error (monitor px)",
         "value": err["median"], "against": "traced screen points"},
        {"stage": "matting", "figure": "photographs", "value": plan.n_images, "against": ""},
    ]  # fmt: skip
    rows += here
    if rep is not None:
        from torchrecon.report import matting_section

        counts = [n for n in ACCURACY_COUNTS if n < plan.n_images]
        curve = {"inside the object": ([], []), "whole image": ([], [])}
        bar = _bar("accuracy", len(counts), args.quiet, "plan")
        for n in counts:
            sc = _plan_scores(scene, out / f"accuracy_{n}", n, background, reference, inside)
            for key, label in (("object", "inside the object"), ("all", "whole image")):
                curve[label][0].append(n)
                curve[label][1].append(sc[key])
            bar.update(1)
        bar.close()
        for key, label in (("object", "inside the object"), ("all", "whole image")):
            curve[label][0].append(plan.n_images)
            curve[label][1].append(scores[key])
        mcap = Capture.open(out / "matting_capture")
        picks = [mcap.frame(i) for i in range(0, len(mcap), max(1, len(mcap) // 4))][:4]
        direct = (trace.object_mask < 0.5) & (trace.rho().amax(-1) > 0)
        matting_section(
            rep, matte, frames + picks, composite, reference, direct=direct, metrics=here,
            accuracy=curve,
        )  # fmt: skip


def _plan_scores(scene, folder: Path, n_images: int, background, reference, inside) -> dict:
    """Composite PSNR of a matte from a plan of ``n_images`` photographs of ``scene`` (the
    accuracy-against-images plot of the report)."""
    from torchrecon.capture.rig import RigCalib
    from torchrecon.capture.simulate import simulate_capture
    from torchrecon.cli.patterns import write_plan_folder
    from torchrecon.eval.matting import composite_psnr
    from torchrecon.matting.matte import extract_matte
    from torchrecon.matting.plan import make_plan

    mon = scene.rig.monitor
    plan = make_plan(mon.n_rows, mon.n_cols, n_images, regions=4, seed=0)
    write_plan_folder(RigCalib.from_virtual_rig(scene.rig), plan, folder / "plan", progress=False)
    simulate_capture(scene, folder / "capture", [str(folder / "plan")], cameras=[0],
                     monitor_positions=[0], angles=[0], progress=False)  # fmt: skip
    composite = extract_matte(folder / "capture").composite(background)
    return composite_psnr(composite, reference, inside)


def _surface_inputs(size: int, n_images: int, seed: int, bar):
    """Four mattes of the virtual lab's sphere (front and back view, monitor near and far),
    their ray correspondences and the true surfaces."""

    from torchrecon.matting.plan import make_plan
    from torchrecon.sim import load_scene
    from torchrecon.surface.matted_views import matted_views

    scene = load_scene(
        SURFACE_SCENE,
        {"rig": {"camera": {"width": size, "height": size, "fov_x": 0.25},
                 "turntable": {"axis_point": [0, 0, 0.1], "axis_dir": [0, 0, 1],
                               "angles": [0.0, math.pi]}}},
    )  # fmt: skip
    mon = scene.rig.monitor
    plan = make_plan(mon.n_rows, mon.n_cols, n_images, regions=4, seed=7)
    mv = matted_views(scene, plan, seed, progress=bar.update)
    views, gts = mv.views, mv.ground_truth
    return views, gts, plan.n_images


def stage_surface(args, out: Path, rep, rows: list[dict], kept: list[str]) -> None:
    import dataclasses

    import torch

    from torchrecon.eval.geometry import surface_metrics
    from torchrecon.surface import PNCConfig, reconstruct

    p = SURFACE_QUICK if args.quick else SURFACE_FULL
    cfg = PNCConfig()
    # the levels' iterations scale; the IOR search and refinement keep theirs (halving them
    # too left the IOR 3x further off, 0.021 against 0.007)
    cfg = dataclasses.replace(
        cfg,
        iters=tuple(max(1, round(i * p["scale"])) for i in cfg.iters),
        lbfgs_iters=tuple(round(i * p["scale"]) for i in cfg.lbfgs_iters),
    )
    bar = _bar("mattes", 4, args.quiet, "matte")
    views, gts, n_images = _surface_inputs(p["size"], p["images"], 0, bar)
    bar.close()
    from torchrecon.cli.surface import surface_progress

    bar, progress = surface_progress(cfg, 1, args.quiet)
    t0 = time.perf_counter()
    try:
        res = reconstruct(views, cfg, progress=progress)
    finally:
        bar.close()
    t_rec = time.perf_counter() - t0
    res.save(out / "surface")
    kept.append(f"{out / 'surface'} (surface.npz, PLY)")
    met = surface_metrics(
        res.depth, res.pca_normals, res.snell_normals, res.valid,
        torch.stack([g["depth"] for g in gts]), torch.stack([g["normal"] for g in gts]),
        torch.stack([g["valid"] for g in gts]), res.ior, 1.5, 0.1,
    )  # fmt: skip
    print(
        f"  2. surface: {p['size']}x{p['size']} px, 4 mattes of {n_images} photographs; ior "
        f"{res.ior:.4f} (true 1.5), depth RMSE {met['depth_rmse_rel'] * 100:.2f} % of the "
        f"diameter, normal error {met['aad_pca_deg']:.2f} deg (PCA), {met['aad_snell_deg']:.2f} "
        f"deg (Snell), {t_rec:.1f} s -> {out / 'surface'}"
    )
    here = [
        {"stage": "surface", "figure": "IOR error", "value": met["ior_error"],
         "against": "true IOR 1.5"},
        {"stage": "surface", "figure": "depth RMSE (% of diameter)",
         "value": met["depth_rmse_rel"] * 100, "against": "traced surfaces"},
        {"stage": "surface", "figure": "mean normal error, PCA (deg)", "value": met["aad_pca_deg"],
         "against": "traced normals"},
        {"stage": "surface", "figure": "mean normal error, Snell (deg)",
         "value": met["aad_snell_deg"], "against": "traced normals"},
    ]  # fmt: skip
    rows += here
    if rep is not None:
        from torchrecon.report import surface_section

        surface_section(rep, res, gts, here)


def stage_fullmodel(args, out: Path, rep, rows: list[dict], kept: list[str]) -> None:
    """The bowl (a concavity no silhouette sees) from a turntable: hull, pairs, loop, mesh."""
    import dataclasses

    from torchrecon.cli.fullmodel import summary_table
    from torchrecon.eval import mesh_errors
    from torchrecon.fullmodel.mesh import export_mesh, preview_images
    from torchrecon.fullmodel.pipeline import FullModelSettings, reconstruct_full
    from torchrecon.fullmodel.simulated import simulate_turntable

    p = FULLMODEL_QUICK if args.quick else FULLMODEL_FULL
    s = FullModelSettings(resolution=p["resolution"], outer_iters=p["rounds"])
    s = dataclasses.replace(
        s, pairs=dataclasses.replace(s.pairs, n_pairs=p["pairs"], stride=p["stride"])
    )
    n_steps = 4 + p["pairs"] + p["rounds"]
    bar = _bar("fullmodel", n_steps, args.quiet)
    bar.set_postfix_str("tracing the turntable views", refresh=True)
    t0 = time.perf_counter()
    sim = simulate_turntable(FULLMODEL_SCENE, n_views=p["views"], size=p["size"], seed=0)
    bar.update(1)

    def say(stage: str, info: dict) -> None:
        if info.get("state") == "start":
            bar.set_postfix_str(stage, refresh=True)
        elif info.get("state") == "done" and stage in ("hull", "mesh"):
            bar.update(1)
        elif "pair" in info or stage == "round":
            bar.update(1)

    def errors(mesh) -> dict:
        return mesh_errors(mesh, sim.mesh, n_samples=10000).as_dict()

    try:
        res = reconstruct_full(sim.views, s, error_fn=errors, progress=say)
        previews = preview_images(res.mesh, n=8, size=160)
    finally:
        bar.close()
    t_full = time.perf_counter() - t0
    folder = out / "fullmodel"
    export_mesh(res.hull_mesh, folder, "hull", ("ply",))
    export_mesh(res.mesh, folder, "model")
    kept.append(f"{folder} (hull.ply, model.ply/.obj/.glb)")
    hull_e = next(st["errors"] for st in res.stages if st["stage"] == "hull")
    final_e = res.stages[-1]["errors"]
    print(
        f"  3. full model: '{sim.name}', {p['views']} views of {p['size']}x{p['size']}, "
        f"{p['resolution']}^3 grid, {p['pairs']} pair(s), {p['rounds']} round(s); Chamfer "
        f"{final_e['chamfer_mm']:.2f} mm (visual hull {hull_e['chamfer_mm']:.2f} mm), "
        f"watertight {res.mesh.is_watertight}, {t_full:.1f} s -> {folder}"
    )
    if not args.quiet:
        print("     " + summary_table(res.stages).replace("\n", "\n     "))
    here = [
        {"stage": "full model", "figure": "Chamfer, final mesh (mm)",
         "value": final_e["chamfer_mm"], "against": "true mesh"},
        {"stage": "full model", "figure": "Chamfer, visual hull (mm)",
         "value": hull_e["chamfer_mm"], "against": "true mesh"},
        {"stage": "full model", "figure": "final / hull Chamfer",
         "value": final_e["chamfer_mm"] / hull_e["chamfer_mm"], "against": "target <= 0.5"},
        {"stage": "full model", "figure": "share within 0.5 mm (%)",
         "value": 100 * final_e["within_tol"], "against": "true mesh"},
    ]  # fmt: skip
    rows += here
    if rep is not None:
        from torchrecon.report import fullmodel_section

        fullmodel_section(rep, res, previews, sim.mesh, here)


def stage_tof(args, out: Path, rep, rows: list[dict], kept: list[str]) -> None:
    import torch

    from torchrecon.cli.tof import cylinders_ply, overlay_png, points_ply
    from torchrecon.eval.detection import instance_records
    from torchrecon.fileio import atomic_write_bytes
    from torchrecon.sim.tof import load_tof_scene, robot_views
    from torchrecon.tof.pipeline import STAGES, default_config_path, detect, load_config

    bar = _bar("tof", 3, args.quiet)
    scene, vset = load_tof_scene(TOF_SCENE)
    T1, T2 = robot_views(**vset)
    f1, f2, P, g1, _ = scene.render_pair(T1, T2, seed=0)
    bar.update(1)
    t0 = time.perf_counter()
    res = detect(f1, f2, P, load_config(default_config_path(), {}))
    t_det = time.perf_counter() - t0
    bar.update(1)
    d = out / "tof"
    d.mkdir(parents=True, exist_ok=True)
    f1.save(d / "view1.npz")
    f2.save(d / "view2.npz")
    overlay = overlay_png(f1, res)
    atomic_write_bytes(d / "detections.json", res.to_json().encode())
    atomic_write_bytes(d / "detections.ply", points_ply(res))
    atomic_write_bytes(d / "cylinders.ply", cylinders_ply(res))
    atomic_write_bytes(d / "overlay.png", overlay)
    kept.append(f"{d} (frames, detections)")
    recs, background = instance_records(
        [x.region for x in res.detections], [x.verdict for x in res.detections],
        [x.stage for x in res.detections], STAGES, g1.object_id, scene.objects,
    )  # fmt: skip
    bar.update(1)
    bar.close()
    glass = [r for r in recs if r.transparent]
    opaque = [r for r in recs if not r.transparent]
    found = sum(r.classified_transparent for r in glass)
    false = sum(r.classified_transparent for r in opaque) + sum(
        res.detections[j].verdict == "transparent" for j in background
    )
    # centroid error of each detected glass against its true centre (view-1 camera frame)
    errs = []
    T_cam_world = torch.linalg.inv(T1)
    for r in glass:
        o = scene.objects[r.object_index]
        if not r.classified_transparent or not hasattr(o, "height"):
            continue
        true_c = (
            T_cam_world[:3, :3]
            @ torch.tensor([o.center[0], o.center[1], 0.5 * o.height], dtype=T1.dtype)
            + T_cam_world[:3, 3]
        )
        cands = [res.detections[j] for j in r.candidates if res.detections[j].cylinder is not None]
        if cands:
            c = cands[0].cylinder.center.to(true_c)
            errs.append(float((c - true_c).norm()))
    med = float(torch.tensor(errs).median()) if errs else math.nan
    print(
        f"  4. tof: {len(res.detections)} candidates; {found} of {len(glass)} glasses detected, "
        f"{false} false detections (of {len(opaque)} opaque objects and the background); "
        f"median cylinder-centre error {med * 100:.2f} cm (view-1 camera frame); detection "
        f"{t_det:.2f} s -> {d}"
    )
    here = [
        {"stage": "tof", "figure": "glasses detected", "value": f"{found} of {len(glass)}",
         "against": "simulator's objects"},
        {"stage": "tof", "figure": "false detections", "value": false,
         "against": f"{len(opaque)} opaque objects + background"},
        {"stage": "tof", "figure": "median cylinder-centre error (cm)", "value": med * 100,
         "against": "true glass centres"},
    ]  # fmt: skip
    rows += here
    if rep is not None:
        from torchrecon.report import tof_section

        tof_section(rep, f1, res, overlay, here)


STAGES_RUN = {
    "matting": stage_matting,
    "surface": stage_surface,
    "fullmodel": stage_fullmodel,
    "tof": stage_tof,
}


def _table(rows: list[dict[str, Any]]) -> str:
    def f(v):
        if isinstance(v, float):
            return "n/a" if not math.isfinite(v) else f"{v:.4g}"
        return str(v)

    w = [max(len(r["stage"]) for r in rows), max(len(r["figure"]) for r in rows)]
    lines = [f"{'stage':{w[0]}s}  {'figure of merit':{w[1]}s}  {'value':>10s}  against"]
    for r in rows:
        lines.append(
            f"{r['stage']:{w[0]}s}  {r['figure']:{w[1]}s}  {f(r['value']):>10s}  {r['against']}"
        )
    return "\n".join(lines)


def _dir_size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def run(args: argparse.Namespace) -> int:
    import torch

    from torchrecon.capture.simulate import prepare_output
    from torchrecon.config import write_resolved_settings
    from torchrecon.errors import FormatError

    stages = [s.strip() for s in args.stages.split(",") if s.strip()]
    bad = [s for s in stages if s not in STAGES_RUN]
    if bad or not stages:
        raise FormatError(
            f"demo --stages: expected a comma-separated list of {', '.join(STAGES_RUN)}, "
            f"found {args.stages!r}"
        )
    if args.threads:
        torch.set_num_threads(args.threads)
    out = args.out or Path(tempfile.mkdtemp(prefix="torchrecon-demo-"))
    prepare_output(out, args.overwrite)
    settings = {
        "scene": args.scene or DEFAULT_SCENE, "images": args.images, "overrides": DEMO_SIZE,
        "quick": args.quick, "stages": stages, "report": args.report,
        "surface": SURFACE_QUICK if args.quick else SURFACE_FULL, "tof_scene": TOF_SCENE,
        "threads": torch.get_num_threads(),
    }  # fmt: skip
    write_resolved_settings(out, "demo", settings)
    rep = None
    if args.report:
        from torchrecon.report import Report

        rep = Report(
            "torchrecon demo" + (" (quick)" if args.quick else ""),
            "the whole pipeline on the virtual lab, every figure against its ground truth",
        )
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    kept: list[str] = [str(out / "settings.json")]
    try:
        for name in ("matting", "surface", "fullmodel", "tof"):
            if name in stages:
                STAGES_RUN[name](args, out, rep, rows, kept)
    except KeyboardInterrupt:
        print("\ndemo: interrupted; kept:", file=sys.stderr)
        for k in kept:
            print(f"  {k}", file=sys.stderr)
        print(
            f"  run it again with --out {out} --overwrite (the demo starts over; each stage "
            "takes minutes at most)",
            file=sys.stderr,
        )
        return 130
    elapsed = time.perf_counter() - t0
    print("\n" + _table(rows))
    timing = f"{elapsed:.1f} s on {torch.get_num_threads()} threads"
    if rep is not None:
        from torchrecon.report import summary_section

        summary_section(rep, rows, f"demo finished in {timing}")
        rep.sections.insert(0, rep.sections.pop())  # the summary first
        path = rep.write(out / "report.html", settings)
        size = path.stat().st_size + _dir_size(out / "report_assets")
        print(f"report: {path} ({size / 1e6:.1f} MB with its assets)")
    print(f"demo: done in {timing}")
    return 0
