"""``torchrecon fullmodel INPUT --out DIR``: the full, watertight model of a transparent object
from a turntable capture.

INPUT is one of

- a views folder (``views.json``, format ``torchrecon.turntable_views``: silhouettes, cameras and
  the surface stage's correspondences per view);
- a turntable capture folder (``capture.json`` and frames) with ``--mattes DIR``, the mattes
  solved per view and monitor position (``torchrecon matte CAPTURE --out DIR/m.npz``);
- a DRT/NeTO capture ``.h5`` (needs ``h5py``; silhouettes and cameras only: one monitor
  position, so no surface-stage pairs: the result is the silhouette-consistent hull);
- a virtual-lab turntable scene ``.yaml`` (simulated here, with its ground truth).

Writes into ``--out``: ``hull.ply`` (the visual hull), ``model.ply``, ``model.obj``,
``model.glb`` (the final mesh), ``previews/view_NN.png`` (shaded turntable renders),
``summary.json`` (per stage: time and, with a ground truth, the errors; the outer loop's
records) and ``settings.json`` (the resolved settings). Nothing is written before every stage
has finished; Ctrl-C leaves no output of this run.

With a ground truth (a scene, or ``--truth MESH``) the summary table gives per stage the
Chamfer and Hausdorff distances (mm and over the bounding-box diagonal), the normal
consistency and the share of the true surface within 0.5 mm.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

from torchrecon.cli._args import (
    add_overrides_option,
    nonnegative_float,
    positive_int,
    refuse_existing,
)
from torchrecon.config import deep_merge, load_yaml_mapping, parse_overrides
from torchrecon.errors import FormatError

OUTPUTS = ("hull.ply", "model.ply", "model.obj", "model.glb", "summary.json", "settings.json")


def _bounded(lo: int, hi: int):
    def parse(text: str) -> int:
        v = positive_int(text)
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"expected an integer in [{lo}, {hi}], found {v}")
        return v

    return parse


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "fullmodel",
        help="full watertight model from a turntable capture (hull, pairs, consolidation, mesh)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "input",
        metavar="INPUT",
        help="views folder, capture folder (with --mattes), DRT/NeTO .h5, or scene .yaml",
    )
    p.add_argument(
        "--mattes", help="a capture's mattes folder (torchrecon matte, one per view and position)"
    )
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--config", help="YAML/JSON file of FullModelSettings fields")
    add_overrides_option(p, "FullModelSettings", "pairs.n_pairs=6")
    p.add_argument("--resolution", type=_bounded(16, 512), help="voxels along the grid's side")
    p.add_argument("--pairs", type=_bounded(0, 360), help="front/back pairs (0: all)")
    p.add_argument("--pair-stride", type=_bounded(1, 16), help="pixel stride of the pairs")
    p.add_argument("--rounds", type=_bounded(0, 50), help="rounds of the outer loop")
    p.add_argument("--truth", help="ground-truth mesh (PLY/OBJ, metres, object frame)")
    p.add_argument("--n-views", type=_bounded(3, 720), default=72, help="views of a scene")
    p.add_argument("--size", type=_bounded(16, 2048), help="image size of a scene (its own)")
    p.add_argument(
        "--noise-px", type=nonnegative_float, default=0.0, help="noise of a scene (monitor px)"
    )
    p.add_argument("--previews", type=_bounded(1, 72), default=8, help="preview images")
    p.add_argument("--threads", type=positive_int, help="torch CPU threads")
    p.add_argument("--overwrite", action="store_true", help="replace an existing result")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--report", action="store_true", help="write report.html into --out")
    p.set_defaults(func=run)


def load_settings(args):
    """The settings: ``--config`` (or the defaults), ``--set`` overrides, then the flags."""
    from torchrecon.fullmodel.pipeline import FullModelSettings

    overrides = parse_overrides(args.overrides)
    if args.config and not Path(args.config).is_file():
        raise FileNotFoundError(f"{args.config}: no such config file")
    d = load_yaml_mapping(args.config, "full-model settings") if args.config else {}
    if overrides:
        FullModelSettings.check_overrides(overrides)
        d = deep_merge(d, overrides)
    flags = {"resolution": args.resolution, "outer_iters": args.rounds}
    d.update({k: v for k, v in flags.items() if v is not None})
    pairs = {"n_pairs": args.pairs, "stride": args.pair_stride}
    pairs = {k: v for k, v in pairs.items() if v is not None}
    if pairs:
        d["pairs"] = {**d.get("pairs", {}), **pairs}
    return FullModelSettings.from_dict(d, str(args.config) if args.config else "fullmodel settings")


def load_input(args):
    """``(views, truth_mesh or None, axis)`` from INPUT."""
    import trimesh

    from torchrecon.fullmodel import read_capture_views, read_drt_h5, read_views_folder

    src = Path(args.input)
    truth = None
    if not src.exists():
        raise FileNotFoundError(f"{src}: no such views folder, .h5 file or scene")
    mattes = getattr(args, "mattes", None)
    if src.is_dir() and (src / "capture.json").is_file():
        if not mattes:
            raise FormatError(
                f"{src}: a capture folder needs --mattes DIR (the mattes solved per view and "
                f"monitor position by torchrecon matte)"
            )
        if not Path(mattes).exists():
            raise FileNotFoundError(f"{mattes}: no such mattes folder")
        views = read_capture_views(src, mattes)
    elif mattes:
        raise FormatError(f"--mattes: expected INPUT to be a capture folder, found {src}")
    elif src.is_dir():
        views = read_views_folder(src)
    elif src.suffix.lower() in (".h5", ".hdf5"):
        views = read_drt_h5(src)
    elif src.suffix.lower() in (".yaml", ".yml"):
        try:
            from torchrecon.fullmodel.simulated import simulate_turntable
        except ImportError:
            raise FormatError(
                f"{src}: turntable scenes need the virtual lab's turntable simulation "
                f"(torchrecon.fullmodel.simulated), which this installation does not have"
            ) from None
        sim = simulate_turntable(
            str(src), n_views=args.n_views, size=args.size, noise_px=args.noise_px, seed=0
        )
        views, truth = sim.views, sim.mesh
    else:
        raise FormatError(
            f"{src}: expected a views folder, a .h5 capture or a scene .yaml, found {src.suffix!r}"
        )
    if args.truth:
        if not Path(args.truth).is_file():
            raise FileNotFoundError(f"{args.truth}: no such ground-truth mesh")
        truth = trimesh.load(args.truth, force="mesh")
    axis = (0.0, 0.0, 1.0)
    for c in views.correspondences or []:
        if c is not None and c.axis_dir is not None:
            axis = tuple(float(v) for v in c.axis_dir)
            break
    return views, truth, axis


def _fmt(x, spec: str) -> str:
    if x is None:  # a dash in the column's width
        return "-".rjust(int(spec.split(".")[0] or 0))
    return format(x, spec)


def summary_table(stages: list[dict]) -> str:
    """One row per stage: time and, where known, the errors to the ground truth."""
    head = (
        f"{'stage':<14} {'time s':>7} {'Chamfer mm':>10} {'/diag':>8} {'Hausd. mm':>9} "
        f"{'/diag':>8} {'normals':>7} {'<=0.5mm':>7}"
    )
    lines = [head, "-" * len(head)]
    for st in stages:
        e = st.get("errors") or {}
        within = e.get("within_tol")
        lines.append(
            f"{st['stage']:<14} {st['seconds']:>7.1f} {_fmt(e.get('chamfer_mm'), '10.3f')} "
            f"{_fmt(e.get('chamfer_rel'), '8.2e')} {_fmt(e.get('hausdorff_mm'), '9.2f')} "
            f"{_fmt(e.get('hausdorff_rel'), '8.2e')} {_fmt(e.get('normal_consistency'), '7.3f')} "
            f"{_fmt(None if within is None else 100 * within, '6.1f')}{'%' if within is not None else ''}"
        )
    return "\n".join(lines)


def run(args) -> int:
    from torchrecon.config import write_resolved_settings
    from torchrecon.eval import mesh_errors
    from torchrecon.fileio import atomic_write_json
    from torchrecon.fullmodel.mesh import export_mesh, preview_images
    from torchrecon.fullmodel.pipeline import reconstruct_full

    out = Path(args.out)
    if not args.overwrite:
        refuse_existing(out, [n for n in OUTPUTS if (out / n).exists()])
    if args.threads:
        torch.set_num_threads(args.threads)
    settings = load_settings(args)
    views, truth, axis = load_input(args)
    t_start = time.perf_counter()

    def say(stage: str, info: dict) -> None:
        if args.quiet:
            return
        st = info.get("state")
        if st == "start":
            extra = f" (round {info['round'] + 1})" if "round" in info else ""
            print(f"fullmodel: {stage}{extra} ...", file=sys.stderr, flush=True)
        elif "pair" in info:
            what = info.get("skipped")
            tail = (
                f"skipped ({what})" if what else f"{info['points']} points, ior {info['ior']:.3f}"
            )
            print(
                f"fullmodel:   pair {info['pair'] + 1}/{info['of']} views {info['views']}: "
                f"{tail}, {info.get('seconds', 0.0):.1f} s",
                file=sys.stderr,
                flush=True,
            )
        elif stage == "round":
            err = info.get("errors") or {}
            ch = f", Chamfer {err['chamfer_mm']:.3f} mm" if "chamfer_mm" in err else ""
            print(
                f"fullmodel:   round {info['round'] + 1}: largest move "
                f"{1e3 * info['max_move']:.3f} mm{ch}",
                file=sys.stderr,
                flush=True,
            )

    error_fn = None
    if truth is not None:

        def error_fn(mesh):
            return mesh_errors(mesh, truth, n_samples=30000).as_dict()

    res = reconstruct_full(views, settings, error_fn=error_fn, progress=say)
    previews = preview_images(res.mesh, n=args.previews, axis=axis)
    summary = {
        "input": str(args.input),
        "views": views.n_views,
        "image_size": list(views.image_size),
        "ior": res.ior,
        "converged": res.converged,
        "stages": res.stages,
        "history": res.history,
        "mesh": res.mesh_record,
        "pairs": None if res.pairs is None else res.pairs.stats,
        "elapsed_s": time.perf_counter() - t_start,
    }
    # every stage finished: write the outputs (each atomically; all removed on Ctrl-C)
    written: list[Path] = []
    try:
        out.mkdir(parents=True, exist_ok=True)
        written += export_mesh(res.hull_mesh, out, "hull", ("ply",))
        written += export_mesh(res.mesh, out, "model")
        from torchrecon.fileio import write_image

        (out / "previews").mkdir(exist_ok=True)
        for k, img in enumerate(previews):
            p = out / "previews" / f"view_{k:02d}.png"
            write_image(p, img, encoding="png8")
            written.append(p)
        atomic_write_json(out / "summary.json", summary)
        written.append(out / "summary.json")
        written.append(
            write_resolved_settings(
                out,
                "fullmodel",
                {
                    "input": args.input,
                    "truth": args.truth,
                    "n_views": args.n_views,
                    "size": args.size,
                    "noise_px": args.noise_px,
                    "settings": settings,
                },
            )
        )
    except KeyboardInterrupt:
        for p in written:
            p.unlink(missing_ok=True)
        raise
    if args.report:
        from torchrecon.report.commands import write_fullmodel_report

        path = write_fullmodel_report(out, res, previews, truth, out / "settings.json")
        print(f"fullmodel: report -> {path}")
    print(summary_table(res.stages))
    print(
        f"fullmodel: {len(res.mesh.faces)} faces, watertight {res.mesh.is_watertight}, "
        f"{summary['elapsed_s']:.1f} s -> {out}"
    )
    return 0
