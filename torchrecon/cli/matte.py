"""``torchrecon matte``: solve the environment matte of a capture folder, one matte per view."""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from torchrecon.cli._args import (
    add_overrides_option,
    add_views_option,
    parse_views,
    positive_int,
    refuse_existing,
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "matte",
        help="solve the environment matte (F, rho, W_row, W_col) of a capture",
        description=(
            "Read CAPTURE (capture.json + frames, with the plan written by 'torchrecon patterns'), "
            "check its frames against the plan, solve every pixel and colour channel and write "
            "the matte (docs/formats-matting.md). A capture with several views (turntable "
            "angles, monitor positions, cameras) gives one matte per view, OUT.viewV.posP.npz "
            "(.camC too when it has several cameras), unless --views, --monitor-position and "
            "--camera narrow it to one; each matte records its view in its metadata."
        ),
    )
    p.add_argument("capture", type=Path, help="capture folder")
    p.add_argument(
        "--solver",
        choices=["cs", "greedy", "fista", "dft"],
        default=None,
        help="cs/greedy: greedy group-sparse (default); fista: L1 by FISTA (slow); "
        "dft: full-sampling baseline (needs a --full plan)",
    )
    p.add_argument("--out", type=Path, required=True, help="matte file to write (.npz)")
    add_views_option(p, parse_views("all"), "default every view of the capture")
    p.add_argument("--camera", type=int, default=None, help="camera index (default every camera)")
    p.add_argument(
        "--monitor-position",
        type=int,
        default=None,
        help="monitor position (default every position)",
    )
    p.add_argument(
        "--width", type=positive_int, default=None, help="adjacent lines per group window (5)"
    )
    p.add_argument("--groups", type=positive_int, default=None, help="windows per pixel (2)")
    p.add_argument(
        "--chunk", type=positive_int, default=None, help="pixel-channels per chunk (49152)"
    )
    p.add_argument(
        "--config", type=Path, default=None, help="YAML file of MattingConfig fields (docs)"
    )
    add_overrides_option(p, "MattingConfig", "residual_factor=8")
    p.add_argument("--threads", type=positive_int, default=None, help="torch CPU threads")
    p.add_argument("--overwrite", action="store_true", help="replace existing mattes")
    p.add_argument(
        "--resume",
        action="store_true",
        help="keep the mattes an interrupted run finished with the same settings and solve "
        "only the others",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--report",
        action="store_true",
        help="write report.html (and report_assets/) next to the mattes",
    )
    p.set_defaults(func=run)


def selected_views(manifest, args: argparse.Namespace, where: str) -> list[dict]:
    """The views of ``manifest`` that ``--views``/``--camera``/``--monitor-position`` select, in
    capture order: ``{"index", "camera", "monitor_position", "turntable_angle"}`` each."""
    from torchrecon.capture.format import view_angles
    from torchrecon.errors import TorchreconError

    angles = view_angles(manifest.frames)
    wanted = set(args.views.resolve(angles, where))
    out: list[dict] = []
    seen: set[tuple[int, int, int]] = set()
    for f in manifest.frames:
        v = next(i for i, a in enumerate(angles) if abs(a - f.turntable_angle) < 1e-9)
        key = (f.camera, f.monitor_position, v)
        if key in seen or v not in wanted:
            continue
        if args.camera is not None and f.camera != args.camera:
            continue
        if args.monitor_position is not None and f.monitor_position != args.monitor_position:
            continue
        seen.add(key)
        out.append(
            {
                "index": v,
                "camera": f.camera,
                "monitor_position": f.monitor_position,
                "turntable_angle": angles[v],
            }
        )
    if not out:
        cams = sorted({f.camera for f in manifest.frames})
        pos = sorted({f.monitor_position for f in manifest.frames})
        raise TorchreconError(
            f"{where}: no frames for --camera {args.camera} --monitor-position "
            f"{args.monitor_position} in the views named; it has cameras {cams}, monitor "
            f"positions {pos}"
        )
    return sorted(out, key=lambda w: (w["index"], w["monitor_position"], w["camera"]))


def matte_paths(out: Path, views: list[dict], n_cameras: int) -> list[Path]:
    """``out`` for one view; ``out.viewV.posP[.camC].npz`` for several."""
    if len(views) == 1:
        return [out]
    stem = out.name[: -len(".npz")]
    names = []
    for w in views:
        cam = f".cam{w['camera']}" if n_cameras > 1 else ""
        names.append(out.with_name(f"{stem}.view{w['index']}.pos{w['monitor_position']}{cam}.npz"))
    return names


def settings_name(matte_path: Path) -> str:
    """The resolved-settings file written next to a matte: ``NAME.settings.json``."""
    return f"{matte_path.stem}.settings.json"


def matting_config(args: argparse.Namespace):
    """The :class:`MattingConfig` of a run: ``--config`` (or the defaults), then ``--set``,
    then the flags given; all checked by the settings layer."""
    from torchrecon.config import parse_overrides
    from torchrecon.matting.config import MattingConfig

    cfg = MattingConfig.from_yaml(args.config, parse_overrides(args.overrides))
    flags = {"solver": args.solver, "width": args.width, "groups": args.groups, "chunk": args.chunk}
    given = {k: v for k, v in flags.items() if v is not None}
    return cfg.replace(**given) if given else cfg


class SolveProgress:
    """A tqdm bar that (re)starts when the solve's total is known: the frames' loading is not
    counted in its rate, so the first ETA is that of the solve (counts pixel-channels of both
    axes, ``px-ch``); at 100 % it says that the flags and the refit of F and rho follow."""

    def __init__(self, bar, desc: str) -> None:
        self.bar, self.desc = bar, desc

    @property
    def total(self):
        return self.bar.total

    @total.setter
    def total(self, value: int) -> None:
        self.bar.set_description_str(self.desc, refresh=False)
        self.bar.reset(total=value)

    def update(self, n: int) -> None:
        self.bar.update(n)
        if self.bar.total is not None and self.bar.n >= self.bar.total:  # what runs after it
            self.bar.set_description_str(f"{self.desc} done; flags and refit of F, rho")


def run(args: argparse.Namespace) -> int:
    import torch

    from torchrecon.capture.format import Capture
    from torchrecon.matting.matte import Matte

    out = args.out if args.out.suffix == ".npz" else args.out.with_name(args.out.name + ".npz")
    cap = Capture.open(args.capture)
    views = selected_views(cap.manifest, args, f"capture {args.capture}")
    paths = matte_paths(out, views, len(cap.manifest.cameras))
    cfg = matting_config(args)
    done = finished_mattes(paths, cfg) if args.resume and not args.overwrite else set()
    existing = [str(p) for p in paths if p.exists() and p not in done]
    if not args.overwrite and not args.resume:
        refuse_existing(
            args.out, existing, "or --resume to keep the mattes finished with the same settings"
        )
    if args.threads:
        torch.set_num_threads(args.threads)
    made = []
    kept: list[Path] = []
    try:
        for view, path in zip(views, paths):
            if path in done:
                print(f"matte: kept {path} (finished before with the same settings)")
                kept.append(path)
                if args.report:
                    made.append((path.name, Matte.load(path)))
                continue
            if args.resume and path.exists():
                print(f"matte: solving {path} again (unfinished, or made with other settings)")
            m = _solve_view(args, cap, cfg, view, path, len(views))
            kept.append(path)
            if args.report:
                made.append((path.name, m))
    except KeyboardInterrupt:
        import sys

        what = (
            f"the {len(kept)} finished of {len(paths)} mattes ({', '.join(map(str, kept))})"
            if kept
            else "nothing (a matte is written whole, once its view is solved)"
        )
        print(
            f"\ntorchrecon matte: interrupted; kept {what}; run the same command with --resume "
            "to solve only the others",
            file=sys.stderr,
        )
        return 130
    if args.report:
        from torchrecon.report.commands import write_matte_report

        rep = write_matte_report(out.parent, made, cap, {"capture": args.capture, "config": cfg})
        print(f"matte: report -> {rep}")
    return 0


def finished_mattes(paths: list[Path], cfg) -> set[Path]:
    """The mattes of ``paths`` that a run with the settings ``cfg`` finished: the matte and its
    settings file exist and the settings record the same :class:`MattingConfig`."""
    from torchrecon.config import read_resolved_settings
    from torchrecon.errors import TorchreconError
    from torchrecon.matting.config import MattingConfig

    done = set()
    for path in paths:
        spath = path.with_name(settings_name(path))
        if not (path.is_file() and spath.is_file()):
            continue
        try:
            doc = read_resolved_settings(spath)
            same = MattingConfig.from_dict(doc["settings"]["config"]) == cfg
        except (TorchreconError, KeyError, TypeError):
            same = False
        if same:
            done.add(path)
    return done


def _solve_view(args, cap, cfg, view: dict, path: Path, n_views: int):
    """Solve, save and summarise the matte of one view; returns it."""
    from tqdm.auto import tqdm

    from torchrecon.config import write_resolved_settings
    from torchrecon.matting.matte import extract_matte

    t0 = time.perf_counter()
    label = f"matte view {view['index']} pos {view['monitor_position']}"
    desc = label if n_views > 1 else "matte"
    bar = tqdm(desc=f"{desc}: loading frames", unit="px-ch", unit_scale=True,
               disable=args.quiet)  # fmt: skip
    try:
        m = extract_matte(
            cap,
            cfg,
            view={k: view[k] for k in ("camera", "monitor_position", "turntable_angle")},
            progress=SolveProgress(bar, f"{desc}: solving"),
        )
    finally:
        bar.close()
    m.meta["view"]["index"] = view["index"]  # extract_matte records the rest
    saved = m.save(path)
    write_resolved_settings(
        path.parent,
        "matte",
        {"capture": args.capture, "out": saved, "view": m.meta["view"],
         "threads": args.threads, "config": cfg},
        name=settings_name(saved),
    )  # fmt: skip
    _report(m, cfg.solver, view, time.perf_counter() - t0, saved, n_views > 1)
    return m


def _report(m, solver: str, view: dict, seconds: float, path: Path, several: bool) -> None:
    s = m.summary()
    gamma = m.meta.get("gamma_estimated")
    gtxt = f", gamma estimated {gamma:.3f} (calibrated {m.gamma:.3f})" if gamma else ""
    deg = math.degrees(view["turntable_angle"])
    vtxt = (
        f"view {view['index']} ({deg:.4g}deg) pos {view['monitor_position']} cam {view['camera']}: "
        if several
        else ""
    )
    channels = int(m.shape[2])
    valid_pc, all_pc = int(m.valid.sum()), int(m.valid.numel())
    print(
        f"matte: {vtxt}solved {s['solved']} of {s['pixels']} pixels ({solver}, "
        f"{m.meta['n_images']} images); {valid_pc} of {all_pc} pixel-channels "
        f"({channels} per pixel) valid; invalid {s['invalid']} pixels (some channel dark "
        f"{s['dark']}, saturated {s['saturated']}, residual {s['residual_flagged']}); "
        f"mean residual {s['mean_residual']:.4f} over the valid pixel-channels; "
        f"{seconds:.1f} s (solve {m.meta['solve_seconds']:.1f} s){gtxt} -> {path}"
    )
