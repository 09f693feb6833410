"""``torchrecon surface``: both surfaces and the IOR of a transparent object from two views.

Inputs, either

- two correspondence files (``front.npz back.npz``, format ``torchrecon.RayCorrespondences``),
  or one folder holding ``front.npz`` and ``back.npz``; or
- four matte files ``FRONT_NEAR FRONT_FAR BACK_NEAR BACK_FAR`` with ``--capture DIR``, whose
  ``capture.json`` gives the camera, the two monitor positions and the turntable;
  ``--views`` names the front and back views (default: the views the mattes record).

- with ``--screen-points``: two screen-point files (``front.npz back.npz``, format
  ``torchrecon.ScreenPoints``: per view the monitor pixel each camera pixel sees at both monitor
  positions, the monitor poses and the camera), checked for the usual convention slips on the
  pixels that see the monitor directly (``--no-convention-check`` to skip); or
- with ``--pairs``: the mattes of any number of turntable views (two per view, one per
  monitor position, each recording its view as ``torchrecon matte`` writes it) and
  ``--capture``; every front/back pair named is solved in one call of ``reconstruct_pairs``.

Writes ``surface.npz``, ``summary.json``, ``front.ply``, ``back.ply``, ``points.ply`` and
``settings.json`` (the resolved settings) into ``--out``; with ``--pairs`` one such folder per
pair (``pair_FRONT_BACK``, view indices) and ``pairs.json`` listing them.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import torch

from torchrecon.cli._args import (
    VIEW_TOLERANCE_DEG,
    VIEWS_HELP,
    ViewSelection,
    add_overrides_option,
    nonnegative_float,
    nonnegative_int,
    parse_views,
    positive_float,
    positive_int,
    refuse_existing,
)
from torchrecon.config import (
    deep_merge,
    load_yaml_mapping,
    parse_overrides,
    write_resolved_settings,
)
from torchrecon.errors import FormatError, ShapeError

DEFAULT_VIEWS = "0deg,180deg"
PAIRS_HELP = (
    "front/back view pairs 'FRONT:BACK[,FRONT:BACK...]', each side a view index or an angle "
    "in degrees (e.g. '0:180deg,90deg:270deg' or '0:2'; a bare front before a back in degrees "
    "is in degrees too), or 'all' (every view with mattes whose "
    "view turned by 180 degrees has mattes too, fronts below 180 degrees)"
)


@dataclass(frozen=True)
class PairSelection:
    """The ``--pairs`` text: ``pairs`` of two :class:`ViewSelection` items each, or all."""

    pairs: tuple[tuple[ViewSelection, ViewSelection], ...] | None
    text: str

    def resolve(
        self, angles: list[float], with_mattes: set[int], where: str
    ) -> list[tuple[int, int]]:
        """View index pairs into ``angles`` (radians); every back is checked to be its front
        turned by pi (within the views' tolerance) and both to have mattes."""
        if self.pairs is None:
            out = []
            for f in sorted(with_mattes):
                if not 0 <= _wrap(math.degrees(angles[f])) < 180.0 - VIEW_TOLERANCE_DEG:
                    continue
                for b in sorted(with_mattes):
                    if (
                        abs(_wrap(math.degrees(angles[b] - angles[f]) - 180.0))
                        <= VIEW_TOLERANCE_DEG
                    ):
                        out.append((f, b))
                        break
            if not out:
                raise FormatError(
                    f"surface --pairs all: {where} has no two views with mattes turned by 180 "
                    f"degrees (views with mattes: {sorted(with_mattes)})"
                )
            return out
        out = []
        for fs, bs in self.pairs:
            (f,) = fs.resolve(angles, where)
            (b,) = bs.resolve(angles, where)
            turn = _wrap(math.degrees(angles[b] - angles[f]))
            if abs(_wrap(turn - 180.0)) > VIEW_TOLERANCE_DEG:
                raise FormatError(
                    f"surface --pairs {fs.text}:{bs.text}: expected the back view turned by 180 "
                    f"degrees from the front, found {turn:.4g} degrees (views {f} and {b})"
                )
            for v in (f, b):
                if v not in with_mattes:
                    raise FormatError(
                        f"surface --pairs {fs.text}:{bs.text}: no mattes of view {v} among the "
                        f"inputs (views with mattes: {sorted(with_mattes)})"
                    )
            out.append((f, b))
        return out


def _wrap(d: float) -> float:
    """Degrees wrapped to (-180, 180]."""
    w = math.fmod(d, 360.0)
    if w > 180.0:
        w -= 360.0
    elif w <= -180.0:
        w += 360.0
    return w


def parse_pairs(text: str) -> PairSelection:
    """``--pairs`` text -> :class:`PairSelection` (an argparse error naming the item)."""
    if text.strip() == "all":
        return PairSelection(None, "all")
    pairs = []
    for raw in text.split(","):
        item = raw.strip()
        if not item:
            continue
        sides = item.split(":")
        if len(sides) == 2 and sides[1].endswith("deg") and not sides[0].endswith("deg"):
            try:  # '0:180deg': a degree suffix on the back names both sides in degrees
                float(sides[0])
                sides[0] = sides[0] + "deg"
            except ValueError:
                pass
        if len(sides) != 2 or not all(sides):
            raise argparse.ArgumentTypeError(
                f"expected FRONT:BACK pairs or 'all', found {item!r} in {text!r}"
            )
        fs, bs = parse_views(sides[0]), parse_views(sides[1])
        if fs.is_all or bs.is_all or len(fs.items) != 1 or len(bs.items) != 1:
            raise argparse.ArgumentTypeError(f"expected one view on each side, found {item!r}")
        pairs.append((fs, bs))
    if not pairs:
        raise argparse.ArgumentTypeError(f"expected at least one pair, found {text!r}")
    return PairSelection(tuple(pairs), text)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "surface",
        help="reconstruct front and back surfaces and the IOR (position-normal consistency)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("inputs", nargs="+", metavar="CORRESPONDENCES_OR_MATTES")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--capture", help="capture folder (calibration) when the inputs are mattes")
    p.add_argument(
        "--views",
        type=parse_views,
        default=None,
        metavar="VIEWS",
        help=f"the front and back views of the four mattes, two of: {VIEWS_HELP}; default the "
        f"views the mattes record, else {DEFAULT_VIEWS}",
    )
    p.add_argument(
        "--pairs", type=parse_pairs, default=None, metavar="PAIRS", help=PAIRS_HELP + " (mattes)"
    )
    p.add_argument(
        "--screen-points",
        action="store_true",
        help="the two inputs are screen-point files (front, back), format torchrecon.ScreenPoints",
    )
    p.add_argument(
        "--no-convention-check",
        action="store_true",
        help="with --screen-points: do not refuse screen points whose direct views fit a "
        "half-pixel shift or a row/column swap better",
    )
    p.add_argument("--camera", type=int, default=0, help="camera index in the capture (mattes)")
    p.add_argument("--config", help="YAML/JSON file of PNCConfig fields")
    add_overrides_option(p, "PNCConfig", "smooth_weight=1e-4")
    p.add_argument("--ior-init", type=float, help="starting refractive index")
    p.add_argument("--fixed-ior", action="store_true", help="keep the IOR at --ior-init")
    p.add_argument(
        "--init",
        type=_init_choice,
        metavar="{inflate,slab,prior:CHECKPOINT}",
        help="initial surfaces: inflate, slab, or prior:CHECKPOINT (a train-prior checkpoint)",
    )
    p.add_argument("--smooth", type=nonnegative_float, help="smoothness weight lambda")
    p.add_argument(
        "--denoise",
        type=_denoise_choice,
        metavar="{N,auto}",
        help="window of the incident-ray denoising fit (default 7; 0 = off, for exact data; "
        "auto: a tenth of the object's width in pixels, at least 7)",
    )
    p.add_argument("--scale", type=positive_float, default=1.0, help="scale every iteration count")
    p.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    p.add_argument(
        "--threads",
        type=positive_int,
        default=1,
        help="torch CPU threads (default 1: one pair solves faster on one thread than on two; "
        "docs/surface.md)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing result")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--report", action="store_true", help="write report.html into --out")
    p.set_defaults(func=run)


def _denoise_choice(text: str) -> int | str:
    """An argparse type: ``auto`` or an integer >= 0 (the denoising window)."""
    if text == "auto":
        return text
    try:
        return nonnegative_int(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"expected an integer >= 0 or auto, found {text!r}"
        ) from None


def _denoise_used(cfg, counts: list[dict]) -> str:
    """The denoising window a run used, in words: ``off``, ``7``, ``auto (13)``, with the
    measured screen-point noise where the rule measured it: ``auto (13, noise 0.55 mm)``."""
    if cfg.denoise_window == "auto":
        used = sorted({int(c["denoise_window"]) for c in counts if "denoise_window" in c})
        noise = sorted({int(c["denoise_noise_um"]) for c in counts if "denoise_noise_um" in c})
        tail = f", noise {'/'.join(f'{n / 1e3:.2f}' for n in noise)} mm" if noise else ""
        return f"auto ({'/'.join(str(w) for w in used) or '?'}{tail})"
    return str(cfg.denoise_window) if int(cfg.denoise_window) > 1 else "off"


def _init_choice(text: str) -> str:
    """An argparse type: ``inflate``, ``slab`` or ``prior:CHECKPOINT``."""
    if text in ("inflate", "slab") or (text.startswith("prior:") and len(text) > 6):
        return text
    raise argparse.ArgumentTypeError(f"expected inflate, slab or prior:CHECKPOINT, found {text!r}")


def _load_config(args):
    """The PNC settings: the ``--config`` file (or the defaults), ``--set`` overrides, then the
    dedicated flags; all checked by :meth:`PNCConfig.from_dict`."""
    from torchrecon.surface.pnc import PNCConfig

    overrides = parse_overrides(args.overrides)
    if args.config and not Path(args.config).is_file():
        raise FileNotFoundError(f"{args.config}: no such config file")
    where = str(args.config) if args.config else "surface settings"
    d = load_yaml_mapping(args.config, "PNC config") if args.config else {}
    if overrides:
        PNCConfig.check_overrides(overrides)
        d = deep_merge(d, overrides)
    flags = {
        "ior_init": args.ior_init,
        "init": None if (args.init or "").startswith("prior:") else args.init,
        "smooth_weight": args.smooth,
        "denoise_window": args.denoise,
    }
    d.update({k: v for k, v in flags.items() if v is not None})
    if args.fixed_ior:
        d.update(estimate_ior=False, search_ior=0.0)
    cfg = PNCConfig.from_dict(d, where)
    if args.scale != 1.0:
        cfg = replace(
            cfg,
            iters=tuple(max(1, round(i * args.scale)) for i in cfg.iters),
            lbfgs_iters=tuple(round(i * args.scale) for i in cfg.lbfgs_iters),
        )
    return cfg


def _views_from_inputs(args, dtype):
    from torchrecon.surface.correspondences import RayCorrespondences

    ins = [Path(x) for x in args.inputs]
    if args.screen_points:
        from torchrecon.surface.screen_points import load_screen_points

        if len(ins) != 2:
            raise FormatError(
                f"surface --screen-points: expected two screen-point files (front, back), found "
                f"{len(ins)} inputs"
            )
        out = []
        for p in ins:
            corr, chk = load_screen_points(p, dtype=dtype, check=not args.no_convention_check)
            print(
                f"surface: {p.name}: screen-point convention {chk.slip!r} (direct views "
                f"{1e3 * chk.distance_given_m:.3g} mm from their rays as given, {chk.n_direct} px)"
            )
            out.append(corr)
        return out
    if len(ins) == 1 and ins[0].is_dir():
        ins = [ins[0] / "front.npz", ins[0] / "back.npz"]
    if len(ins) == 2:
        if args.views is not None:
            raise FormatError(
                "surface --views: names the views of four matte inputs; correspondence files "
                "already hold their view"
            )
        return [RayCorrespondences.load(p, dtype=dtype) for p in ins]
    if len(ins) == 4:
        if not args.capture:
            raise FormatError(
                "surface: expected --capture CAPTURE (the calibration) with four matte inputs"
            )
        return _views_from_mattes(ins, Path(args.capture), args, dtype)
    raise FormatError(
        f"surface: expected two correspondence files, one folder with front.npz and back.npz, "
        f"or four mattes; found {len(ins)} inputs"
    )


def _views_from_mattes(ins, capture_dir, args, dtype):
    from torchrecon.capture.format import CaptureManifest, view_angles
    from torchrecon.matting.matte import Matte
    from torchrecon.surface.from_capture import correspondences_from_capture

    man = CaptureManifest.load(capture_dir)
    mattes = [Matte.load(p) for p in ins]
    angles = view_angles(man.frames)
    views = args.views
    if views is None:  # the views the mattes were solved for, else the front and the back
        rec = [(m.meta.get("view") or {}).get("turntable_angle") for m in mattes]
        if rec[0] is not None and rec[2] is not None:
            views = ViewSelection((math.degrees(rec[0]), math.degrees(rec[2])), "(from the mattes)")
        else:
            views = parse_views(DEFAULT_VIEWS)
    idx = views.resolve(angles, f"capture {capture_dir}")
    if len(idx) != 2 or idx[0] == idx[1]:
        raise FormatError(
            f"surface --views {views.text}: expected two different views (front, back) for the "
            f"four mattes, found {len(idx)} ({idx})"
        )
    by_view = {(v, p): mattes[2 * k + j] for k, v in enumerate(idx) for j, p in enumerate((0, 1))}
    return correspondences_from_capture(man, by_view, idx, camera=args.camera, dtype=dtype)


def _pairs_from_mattes(args, dtype):
    """``(pairs, views)``: the view index pairs ``--pairs`` names and, per pair, its
    ``[front, back]`` correspondences, from mattes that record their view."""
    from torchrecon.capture.format import CaptureManifest, view_angles
    from torchrecon.matting.matte import Matte
    from torchrecon.surface.from_capture import correspondences_from_capture

    if not args.capture:
        raise FormatError("surface --pairs: expected --capture CAPTURE (the calibration)")
    if args.views is not None:
        raise FormatError("surface: --views names the two views of four mattes; use --pairs only")
    capture_dir = Path(args.capture)
    man = CaptureManifest.load(capture_dir)
    angles = view_angles(man.frames) or [0.0]
    deg = [math.degrees(a) for a in angles]
    by_view = {}
    for path in args.inputs:
        m = Matte.load(path)
        rec = m.meta.get("view") or {}
        a, pos = rec.get("turntable_angle"), rec.get("monitor_position")
        if a is None or pos is None:
            raise FormatError(
                f"{path}: expected a matte that records its view (turntable_angle, "
                f"monitor_position, as torchrecon matte writes them) for --pairs, found none"
            )
        dist = [abs(_wrap(d - math.degrees(float(a)))) for d in deg]
        v = min(range(len(deg)), key=dist.__getitem__)
        if dist[v] > VIEW_TOLERANCE_DEG:
            raise FormatError(
                f"{path}: the matte's view at {math.degrees(float(a)):.4g}deg is not a view of "
                f"capture {capture_dir}"
            )
        if (v, int(pos)) in by_view:
            raise FormatError(f"{path}: a second matte of view {v} at monitor position {pos}")
        by_view[(v, int(pos))] = m
    complete = {v for v, p in by_view if p == 0 and (v, 1) in by_view}
    pairs = args.pairs.resolve(angles, complete, f"capture {capture_dir}")
    need = sorted({v for pr in pairs for v in pr})
    corr = correspondences_from_capture(
        man, {k: by_view[k] for k in by_view if k[0] in need and k[1] in (0, 1)}, need,
        camera=args.camera, dtype=dtype,
    )  # fmt: skip
    at = dict(zip(need, corr, strict=True))
    return pairs, [[at[f], at[b]] for f, b in pairs]


def surface_progress(cfg, n_pairs: int, quiet: bool):
    """A progress bar over every phase of :func:`~torchrecon.surface.reconstruct` (the coarse
    IOR search, the levels' iterations, the IOR refinements: each counts, and the bar says which
    runs) for ``n_pairs`` pairs, and the callback that drives it."""
    from tqdm import tqdm

    from torchrecon.surface.pnc import progress_steps

    total = n_pairs * progress_steps(cfg)
    bar = tqdm(total=total, desc="surface", unit="step", disable=quiet, leave=False)
    first = "IOR search at the coarsest level" if cfg.search_rounds > 0 else "level 0"
    bar.set_postfix_str(first, refresh=True)

    def progress(rec: dict) -> None:
        bar.update(1)
        phase = rec.get("phase")
        where = f"pair {rec['pair']}, " if "pair" in rec else ""
        if phase is None:
            what = f"level {rec['level']} iteration"
        else:
            what = f"{phase} round {rec['round']}/{rec['rounds']}"
        bar.set_postfix_str(f"{where}{what}, E {rec['energy']:.3g}, ior {rec['ior']:.4f}")

    return bar, progress


def _run_pairs(args, cfg, dtype) -> int:
    """``--pairs``: every pair in one :func:`reconstruct_pairs` call, one folder each."""

    from torchrecon.fileio import atomic_write_json
    from torchrecon.surface.pnc import reconstruct_pairs

    out = Path(args.out)
    if (out / "pairs.json").exists() and not args.overwrite:
        refuse_existing(out, ["pairs.json"])
    pairs, views = _pairs_from_mattes(args, dtype)
    bar, progress = surface_progress(cfg, len(pairs), args.quiet)
    try:
        results = reconstruct_pairs(views, cfg, progress=progress)
    finally:
        bar.close()
    listing = []
    for (f, b), res in zip(pairs, results, strict=True):
        name = f"pair_{f}_{b}"
        res.save(out / name)
        s = res.summary()
        listing.append(
            {"front": f, "back": b, "folder": name, "ior": s["ior"], "energy": s["energy"],
             "coverage": s["coverage"], "elapsed_s": s["elapsed_s"]}
        )  # fmt: skip
        cov = "/".join("-" if c is None else f"{100 * c:.0f}%" for c in s["coverage"])
        print(f"surface: pair {f}:{b}: ior {s['ior']:.4f}, coverage {cov} -> {out / name}")
    write_resolved_settings(
        out,
        "surface",
        {"inputs": args.inputs, "capture": args.capture, "pairs": args.pairs.text,
         "camera": args.camera, "dtype": args.dtype, "config": cfg},
    )  # fmt: skip
    atomic_write_json(out / "pairs.json", {"format": "torchrecon.surface_pairs", "pairs": listing})
    t = sum(r.elapsed_s for r in results)
    print(f"surface: {len(pairs)} pair(s), {t:.1f} s ({t / len(pairs):.1f} s per pair) -> {out}")
    return 0


def _prior_start(args, cfg, views):
    """``surface --init prior:CKPT``: PNC starts from the prior's depths and, with an IOR head,
    its IOR, the IOR search narrowed about it (``prior_config``); a field the user set
    (``--ior-init``, ``--fixed-ior``, ``--set``, ``--config``) stays as the user set it.
    Returns the settings, the starting depths and what the prior set (for settings.json)."""
    from torchrecon.prior import DepthPrior, prior_config, search_width

    path = args.init[len("prior:") :]
    prior = DepthPrior.load(path)
    start = prior.predict_start(views)
    keep = set(parse_overrides(args.overrides))
    if args.config:
        keep |= set(load_yaml_mapping(args.config, "PNC config"))
    if args.ior_init is not None:
        keep.add("ior_init")
    if args.scale != 1.0:  # --scale set the iteration counts
        keep |= {"iters", "lbfgs_iters"}
    width = search_width(prior)
    cfg, info = prior_config(cfg, start, width, keep=keep)
    info = {"checkpoint": path, "version": prior.meta.get("version"), "width": width, **info}
    what = "depths" if start.ior is None else f"depths, ior {start.ior:.4f}"
    if info["set"]:
        what += ", " + ", ".join(
            f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in info["set"].items()
        )
    print(f"surface: start from the prior {path}: {what}")
    return cfg, start.depths, info


def run(args) -> int:
    """Run ``torchrecon surface`` on ``--threads`` torch threads; the caller's count is restored
    after (the command also runs in-process, from tests and notebooks)."""
    before = torch.get_num_threads()
    torch.set_num_threads(args.threads)
    try:
        return _run(args)
    finally:
        torch.set_num_threads(before)


def _run(args) -> int:

    from torchrecon.surface.pnc import reconstruct

    out = Path(args.out)
    dtype = getattr(torch, args.dtype)
    cfg = _load_config(args)
    if args.pairs is not None and (args.init or "").startswith("prior:"):
        raise FormatError(
            "surface --pairs: expected --init inflate or slab, found --init prior: (the prior "
            "starts one front/back pair: run the pairs one by one)"
        )
    if args.pairs is not None:
        return _run_pairs(args, cfg, dtype)
    if (out / "surface.npz").exists() and not args.overwrite:
        refuse_existing(out, ["surface.npz"])
    views = _views_from_inputs(args, dtype)
    for k, v in enumerate(views):
        if v.n_valid == 0:
            raise ShapeError(f"{args.inputs[min(k, len(args.inputs) - 1)]}: no valid pixels")
    bar, progress = surface_progress(cfg, 1, args.quiet)
    init_depths = prior_info = None
    if (args.init or "").startswith("prior:"):  # the prior only changes where PNC starts
        cfg, init_depths, prior_info = _prior_start(args, cfg, views)
    try:
        res = reconstruct(views, cfg, progress=progress, init_depths=init_depths)
    finally:
        bar.close()
    res.save(out)
    write_resolved_settings(
        out,
        "surface",
        {"inputs": args.inputs, "capture": args.capture, "screen_points": args.screen_points,
         "views": None if args.views is None else args.views.text,
         "camera": args.camera, "dtype": args.dtype, "init": args.init, "prior": prior_info,
         "config": cfg},
    )  # fmt: skip
    s = res.summary()
    solved = "+".join(str(n) for n in s["solved_pixels"])
    valid_in = "+".join(str(c.get("valid_in", 0)) for c in s["counts"])
    masked = {}
    for c in s["counts"]:
        for k in ("nan", "short_baseline", "ray_gap", "no_screen_point", "masked_back"):
            masked[k] = masked.get(k, 0) + int(c.get(k, 0))
    print(
        f"surface: ior {s['ior']:.4f}, energy {s['energy']:.3g}, solved {solved} of {valid_in} "
        f"valid px, masked {json.dumps(masked)}, denoise window {_denoise_used(cfg, s['counts'])}, "
        f"{s['elapsed_s']:.1f} s -> {out}"
    )
    if args.report:
        from torchrecon.report.commands import write_surface_report

        print(f"surface: report -> {write_surface_report(out, res, out / 'settings.json')}")
    return 0
