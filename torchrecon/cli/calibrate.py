"""``torchrecon calibrate {camera,monitor,gamma,gamma-ramp,turntable,tof-pose}``.

Each step reads photos (image files, folders of them, or a capture folder), prints what it
measured with a verdict, and writes the result into the rig file (``--rig RIG.json``, format
``torchrecon.rig``) and, with ``--capture DIR``, into that capture's ``capture.json``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from torchrecon.cli._args import nonnegative_int, positive_float, positive_int

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".npy", ".exr")


def _photos(paths: list[Path]) -> list[Path]:
    from torchrecon.errors import TorchreconError

    out: list[Path] = []
    for p in paths:
        if p.is_dir():
            if (p / "capture.json").is_file():
                from torchrecon.capture.format import Capture

                cap = Capture.open(p)
                out.extend(cap.frame_path(f) for f in cap.manifest.frames)
            else:
                out.extend(sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES))
        elif p.is_file():
            out.append(p)
        else:
            raise TorchreconError(f"calibrate: expected a photo or a folder at {p}, found none")
    if not out:
        raise TorchreconError(f"calibrate: no photos found in {', '.join(map(str, paths))}")
    return out


def _read(path: Path):
    from torchrecon.fileio import read_image

    return read_image(path, channels=3)


def _board(args):
    from torchrecon.calib import Board

    return Board(
        args.cols,
        args.rows,
        args.square,
        kind="charuco" if args.charuco else "checkerboard",
        marker_m=args.marker or 0.0,
        dictionary=args.dictionary,
    )


def _board_args(p: argparse.ArgumentParser, required: bool = True) -> None:
    """The board's ``--cols --rows --square --charuco --marker --dictionary`` (what
    :func:`_board` reads); ``required=False`` where the board is optional (``tof-pose --given``)."""
    p.add_argument(
        "--cols",
        type=positive_int,
        required=required,
        help="inner corners along the board's width (ChArUco: squares)",
    )
    p.add_argument(
        "--rows",
        type=positive_int,
        required=required,
        help="inner corners along the board's height (ChArUco: squares)",
    )
    p.add_argument(
        "--square",
        type=positive_float,
        required=required,
        metavar="M",
        help="square side in metres",
    )
    p.add_argument("--charuco", action="store_true", help="a ChArUco board (needs cv2.aruco)")
    p.add_argument(
        "--marker",
        type=positive_float,
        default=None,
        metavar="M",
        help="ChArUco marker side in metres",
    )
    p.add_argument("--dictionary", default="DICT_4X4_50", help="ChArUco dictionary")


def _out_args(p: argparse.ArgumentParser, rig_required: bool = True) -> None:
    p.add_argument(
        "--rig", type=Path, required=rig_required, help="rig file to update (created if missing)"
    )
    p.add_argument(
        "--capture",
        type=Path,
        default=None,
        help="also write the result into this capture's capture.json",
    )


def _camera(rig, index: int):
    from torchrecon.errors import CalibrationError

    if index >= len(rig.cameras):
        raise CalibrationError(
            f"calibrate: the rig has no calibrated camera {index}; run 'torchrecon calibrate camera' first"
        )
    return rig.cameras[index]


def _finish(args, rig) -> None:
    from torchrecon.capture.rig import apply_to_capture

    if args.rig is not None:
        rig.save(args.rig)
        print(f"  -> {args.rig}")
    if args.capture is not None:
        print(f"  -> {apply_to_capture(args.capture, rig)}")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate",
        help="calibrate the rig: camera, monitor pose, gamma, turntable axis, ToF pose",
        description="Calibrate the rig step by step (docs/rig.md); each step updates --rig.",
    )
    steps = p.add_subparsers(dest="step", metavar="STEP", required=True)
    _register_camera(steps)
    _register_monitor(steps)
    _register_gamma(steps)
    _register_gamma_ramp(steps)
    _register_turntable(steps)
    _register_tof_pose(steps)
    _register_sample(steps)


def _register_sample(steps: argparse._SubParsersAction) -> None:
    s = steps.add_parser(
        "sample",
        help="write sample photos (board, monitor, turntable) with their true answers, to try "
        "the other steps without a rig",
    )
    s.add_argument("--out", type=Path, required=True, help="folder to write (must not exist)")
    s.add_argument("--seed", type=nonnegative_int, default=0, help="board poses' seed (default 0)")
    s.set_defaults(func=run_sample)


def _register_camera(steps: argparse._SubParsersAction) -> None:
    c = steps.add_parser("camera", help="intrinsics + distortion from board photos")
    c.add_argument("photos", nargs="+", type=Path, help="photos (files, folders or a capture)")
    _board_args(c)
    c.add_argument(
        "--camera-index", type=nonnegative_int, default=0, help="which rig camera (default 0)"
    )
    c.add_argument(
        "--max-rms",
        type=positive_float,
        default=1.0,
        metavar="PX",
        help="refuse above this RMS error (default 1 px)",
    )
    c.add_argument("--distortion", choices=["k1k2p1p2k3", "k1k2p1p2", "none"], default="k1k2p1p2k3")
    _out_args(c)
    c.set_defaults(func=run_camera)


def _register_monitor(steps: argparse._SubParsersAction) -> None:
    m = steps.add_parser("monitor", help="monitor pose from a photo of checker:N shown on it")
    m.add_argument("photo", type=Path, help="photo of the monitor showing the checker:N image")
    m.add_argument(
        "--square-px", type=positive_int, required=True, help="N of the checker:N image shown"
    )
    m.add_argument(
        "--position",
        type=nonnegative_int,
        default=0,
        help="monitor position index to set (default 0)",
    )
    m.add_argument("--camera-index", type=nonnegative_int, default=0)
    m.add_argument(
        "--monitor-rows",
        type=positive_int,
        default=None,
        help="monitor pixels (if the rig has no monitor yet)",
    )
    m.add_argument("--monitor-cols", type=positive_int, default=None)
    m.add_argument(
        "--width-m", type=positive_float, default=None, help="active area width in metres"
    )
    m.add_argument(
        "--height-m", type=positive_float, default=None, help="active area height in metres"
    )
    _out_args(m)
    m.set_defaults(func=run_monitor)


def _register_gamma(steps: argparse._SubParsersAction) -> None:
    g = steps.add_parser(
        "gamma", help="monitor gamma from photos of a grey ramp (a capture of gamma-ramp images)"
    )
    g.add_argument(
        "capture_dir",
        type=Path,
        help="capture of the ramp images ('acquire' of 'gamma-ramp' output)",
    )
    _out_args(g)
    g.set_defaults(func=run_gamma)


def _register_gamma_ramp(steps: argparse._SubParsersAction) -> None:
    r = steps.add_parser(
        "gamma-ramp", help="write the grey ramp images to show for 'calibrate gamma'"
    )
    r.add_argument("--out", type=Path, required=True, help="folder for ramp_KK.png")
    r.add_argument("--monitor-rows", type=positive_int, required=True)
    r.add_argument("--monitor-cols", type=positive_int, required=True)
    r.add_argument("--levels", type=positive_int, default=9, help="grey levels (default 9)")
    r.set_defaults(func=run_gamma_ramp)


def _register_turntable(steps: argparse._SubParsersAction) -> None:
    t = steps.add_parser("turntable", help="turntable axis from board photos at several angles")
    t.add_argument(
        "photos",
        nargs="+",
        type=Path,
        help="one photo per angle (>= 3, >= 30 degrees apart in total)",
    )
    _board_args(t)
    t.add_argument("--camera-index", type=nonnegative_int, default=0)
    _out_args(t)
    t.set_defaults(func=run_turntable)


def _register_tof_pose(steps: argparse._SubParsersAction) -> None:
    f = steps.add_parser("tof-pose", help="relative pose of two ToF views from a board, or given")
    f.add_argument("view1", type=Path, help="ToF frame of view 1 (.npz)")
    f.add_argument("view2", type=Path, help="ToF frame of view 2 (.npz)")
    f.add_argument(
        "--given",
        type=Path,
        default=None,
        help="pose file from the robot instead of a board (.json/.npy/.txt, 4x4)",
    )
    _board_args(f, required=False)
    f.add_argument("--out", type=Path, required=True, help="pose JSON to write (T_view1_view2)")
    f.add_argument("--rig", type=Path, default=None, help="also record the pose in this rig file")
    f.set_defaults(func=run_tof_pose)


def run_sample(args) -> int:
    from torchrecon.calib.samples import write_calibration_samples
    from torchrecon.errors import TorchreconError

    if args.out.exists() and any(args.out.iterdir()):
        raise TorchreconError(f"calibrate sample: expected a new or empty folder, found {args.out}")
    truth = write_calibration_samples(args.out, seed=args.seed)
    n = len(list((args.out / "camera").glob("*.png")))
    print(
        f"calibrate sample: {n} board photos, 1 monitor photo, {len(truth['turntable']['angles_deg'])} "
        f"turntable photos and truth.json -> {args.out}; try:"
    )
    print((args.out / "commands.txt").read_text().rstrip())
    return 0


def run_camera(args) -> int:
    from torchrecon.calib import calibrate_camera
    from torchrecon.capture.rig import RigFile

    photos = _photos(args.photos)
    res = calibrate_camera(
        [_read(p) for p in photos], _board(args), max_rms=args.max_rms, distortion=args.distortion
    )
    rig = RigFile.load_or_new(args.rig)
    name = f"cam{args.camera_index}"
    T = None
    if args.camera_index < len(rig.cameras):
        T = rig.cameras[args.camera_index].T_world_cam
        name = rig.cameras[args.camera_index].name
    calib = res.to_calib(name, T)
    if len(rig.cameras) < args.camera_index:
        from torchrecon.errors import CalibrationError

        raise CalibrationError(
            f"calibrate camera: calibrate cameras 0..{args.camera_index - 1} first"
        )
    if args.camera_index < len(rig.cameras):
        rig.cameras[args.camera_index] = calib
    else:
        rig.cameras.append(calib)
    rig.reports[f"camera{args.camera_index}"] = {
        "rms_px": res.rms,
        "verdict": res.verdict,
        "views": len(res.used),
        "photos": len(photos),
        "per_view_rms_px": res.per_view_rms.tolist(),
    }
    print(
        f"calibrate camera: {res.summary()}; board found in {len(res.used)} of {len(photos)} photos"
    )
    _finish(args, rig)
    return 0


def run_monitor(args) -> int:
    import torch

    from torchrecon.calib import monitor_pose
    from torchrecon.capture.format import MonitorCalib
    from torchrecon.capture.rig import RigFile
    from torchrecon.errors import CalibrationError

    rig = RigFile.load_or_new(args.rig)
    cam = _camera(rig, args.camera_index)
    mon = rig.monitor
    n_rows = args.monitor_rows or (mon.n_rows if mon else None)
    n_cols = args.monitor_cols or (mon.n_cols if mon else None)
    wm = args.width_m or (mon.width_m if mon else None)
    hm = args.height_m or (mon.height_m if mon else None)
    if None in (n_rows, n_cols, wm, hm):
        raise CalibrationError(
            "calibrate monitor: the rig has no monitor yet; give --monitor-rows, --monitor-cols, --width-m, --height-m"
        )
    est = monitor_pose(
        _read(args.photo),
        cam.K,
        cam.distortion or [0.0] * 5,
        n_rows,
        n_cols,
        wm,
        hm,
        args.square_px,
    )
    T_world_monitor = cam.T_world_cam.double() @ est.T
    if mon is None:
        mon = MonitorCalib(n_rows, n_cols, wm, hm, [T_world_monitor])
    positions = list(mon.positions) if (mon.n_rows, mon.n_cols) == (n_rows, n_cols) else []
    if args.position > len(positions):
        raise CalibrationError(
            f"calibrate monitor: set positions 0..{args.position - 1} first (found {len(positions)})"
        )
    if args.position == len(positions):
        positions.append(T_world_monitor)
    else:
        positions[args.position] = T_world_monitor
    rig.monitor = MonitorCalib(n_rows, n_cols, wm, hm, positions, mon.gamma, mon.brightness)
    rig.reports[f"monitor{args.position}"] = {
        "rms_px": est.rms,
        "verdict": est.verdict,
        "corners": est.n_points,
    }
    dist = float(torch.linalg.norm(est.T[:3, 3]))
    print(
        f"calibrate monitor: position {args.position} at {dist:.3f} m from camera {args.camera_index}, "
        f"RMS reprojection error {est.rms:.3f} px ({est.verdict}) over {est.n_points} corners"
    )
    _finish(args, rig)
    return 0


def run_gamma(args) -> int:
    import torch

    from torchrecon.calib import fit_gamma, screen_mask
    from torchrecon.capture.format import Capture, MonitorCalib
    from torchrecon.capture.monitor_images import shown_image
    from torchrecon.capture.rig import RigFile
    from torchrecon.errors import CalibrationError

    cap = Capture.open(args.capture_dir)
    # the shown images: monitor_image files (checked against the plan where it defines them),
    # or a plan's own uniform frames (black, white, grey) where no file was written
    uniform = ("black", "white", "gray")
    pos = [
        i
        for i, f in enumerate(cap.manifest.frames)
        if f.monitor_image is not None or (f.pattern or {}).get("kind") in uniform
    ]
    shown = [shown_image(cap.root, cap.manifest, i) for i in pos]
    pos = [i for i, img in zip(pos, shown) if img is not None]
    shown = [img for img in shown if img is not None]
    if len(pos) < 4:
        raise CalibrationError(
            f"calibrate gamma: {args.capture_dir} has {len(pos)} frames with a monitor image, expected >= 4 grey levels"
        )
    values = torch.tensor([float(img.mean()) for img in shown], dtype=torch.float64)
    photos = cap.frames(pos)
    mask = screen_mask(photos)
    measured = photos.double().mean(-1)[:, mask].mean(-1)
    fit = fit_gamma(values, measured)
    rig = RigFile.load_or_new(args.rig)
    if rig.monitor is None:
        m = cap.manifest.monitor
        if m is None:
            raise CalibrationError(
                "calibrate gamma: run 'calibrate monitor' first (the rig has no monitor)"
            )
        rig.monitor = m
    mon = rig.monitor
    rig.monitor = MonitorCalib(
        mon.n_rows,
        mon.n_cols,
        mon.width_m,
        mon.height_m,
        mon.positions,
        fit.gamma,
        max(fit.brightness, 1e-6),
    )
    rig.reports["gamma"] = {
        "gamma": fit.gamma,
        "brightness": fit.brightness,
        "black": fit.black,
        "rms": fit.rms,
        "levels": len(pos),
    }
    verdict = "good" if fit.rms < 0.01 else "noisy"
    print(
        f"calibrate gamma: gamma {fit.gamma:.3f}, brightness {fit.brightness:.4f}, black level {fit.black:.4f} "
        f"(fit RMS {fit.rms:.4f}, {verdict}) from {len(pos)} grey levels over {int(mask.sum())} screen pixels"
    )
    _finish(args, rig)
    return 0


def run_gamma_ramp(args) -> int:
    import torch

    from torchrecon.fileio import write_image

    if args.levels < 4:
        from torchrecon.errors import CalibrationError

        raise CalibrationError(f"gamma-ramp: expected >= 4 levels, found {args.levels}")
    args.out.mkdir(parents=True, exist_ok=True)
    for k in range(args.levels):
        v = round(255 * k / (args.levels - 1)) / 255.0
        img = torch.full((args.monitor_rows, args.monitor_cols, 3), v)
        write_image(args.out / f"ramp_{k:02d}.png", img, "png8")
    print(
        f"gamma-ramp: {args.levels} grey images -> {args.out}; acquire them, then 'calibrate gamma CAPTURE'"
    )
    return 0


def run_turntable(args) -> int:
    import torch

    from torchrecon.calib import board_pose, turntable_axis
    from torchrecon.capture.rig import RigFile
    from torchrecon.errors import CalibrationError

    rig = RigFile.load_or_new(args.rig)
    cam = _camera(rig, args.camera_index)
    board = _board(args)
    photos = _photos(args.photos)
    poses, missing = [], []
    for p in photos:
        est = board_pose(_read(p), board, cam.K, cam.distortion or [0.0] * 5)
        if est is None:
            missing.append(p.name)
        else:
            poses.append(est.T)
    if len(poses) < 3:
        raise CalibrationError(
            f"calibrate turntable: the board was found in {len(poses)} of {len(photos)} photos, expected >= 3"
            + (f" (not in {', '.join(missing[:5])})" if missing else "")
        )
    fit = turntable_axis(torch.stack(poses), board.object_points())
    rig.turntable = fit.to_world(cam.T_world_cam.double())
    rig.reports["turntable"] = {
        "rms_m": fit.rms_m,
        "angles_deg": [math.degrees(a) for a in fit.angles.tolist()],
        "views": len(poses),
    }
    angles = ", ".join(f"{math.degrees(a):.1f}" for a in fit.angles.tolist())
    verdict = "good" if fit.rms_m < 1e-3 else "poor (board moved on the table?)"
    print(
        f"calibrate turntable: axis through {[round(x, 4) for x in rig.turntable.point.tolist()]} "
        f"along {[round(x, 4) for x in rig.turntable.dir.tolist()]} (world); circle-fit RMS {1000 * fit.rms_m:.2f} mm "
        f"({verdict}); angles {angles} degrees"
    )
    _finish(args, rig)
    return 0


def run_tof_pose(args) -> int:
    from torchrecon.calib import tof_pose_from_marker
    from torchrecon.capture.rig import RigFile
    from torchrecon.errors import CalibrationError
    from torchrecon.tof_frame import ToFFrame, load_pose, save_pose

    if args.given is not None:
        T = load_pose(args.given)
        rms = None
    else:
        if None in (args.cols, args.rows, args.square):
            raise CalibrationError(
                "calibrate tof-pose: give --given POSE or the board (--cols --rows --square)"
            )
        T, rms = tof_pose_from_marker(
            ToFFrame.load(args.view1), ToFFrame.load(args.view2), _board(args)
        )
    save_pose(args.out, T)
    if args.rig is not None:
        rig = RigFile.load_or_new(args.rig)
        rig.tof = {"T_view1_view2": T.tolist()}
        if rms is not None:
            rig.reports["tof_pose"] = {"rms_m": rms}
        rig.save(args.rig)
    moved = float(T[:3, 3].norm())
    how = "given" if rms is None else f"from the board, RMS {1000 * rms:.1f} mm"
    print(f"calibrate tof-pose: views {moved:.3f} m apart ({how}) -> {args.out}")
    return 0
