"""Simulated captures: render a virtual-lab scene under a list of monitor images into a capture
folder, exactly as a real rig would record it, plus its ground truth.

The monitor images come from named test images (``black``, ``checker:32``, ...), image files,
or a capture plan folder written by ``torchrecon patterns`` (its ``capture.json`` says, frame by
frame, which monitor image to show and which file the photograph must get). The simulated
camera noise of each frame is drawn from a generator seeded by ``(seed, frame index)``, so the
same frame always gets the same noise however the frames are batched or resumed.
"""

from __future__ import annotations

import itertools
import os
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

from torchrecon.capture.format import (
    MANIFEST_NAME,
    CaptureManifest,
    FrameRecord,
    frame_suffix,
    rig_calibration,
    write_frame,
)
from torchrecon.capture.ground_truth import GT_DIRNAME, GroundTruthView, save_ground_truth
from torchrecon.capture.monitor_images import (
    PLAN_SCHEME,
    PlanImages,
    is_named,
    named_monitor_image,
)
from torchrecon.errors import FormatError, TorchreconError
from torchrecon.fileio import atomic_write_bytes, read_image, write_image


@dataclass
class MonitorFrame:
    """One monitor image to show: where it comes from and where its photograph goes."""

    name: str
    file: str  # the photograph's path relative to the capture folder
    pattern: dict[str, Any]
    image_path: Path | None = None  # a file to read the image from
    spec: str | None = None  # or a named image
    monitor_image: str | None = None  # path (relative to the capture) where the shown image is kept
    camera: int | None = None  # a plan may fix the view; None = every selected view
    monitor_position: int | None = None
    turntable_angle: float | None = None
    plan: PlanImages | None = None  # or frame ``plan_index`` of a plan that defines the image
    plan_index: int | None = None

    def load(self, n_rows: int, n_cols: int, gamma: float) -> torch.Tensor:
        """The display values ``(n_rows, n_cols, 3)`` to show. A plan's frame is rendered from
        the plan (its recorded gamma and bits: the image it always showed); where the plan
        folder also holds the image file, the file must be that image."""
        if self.spec is not None:
            return named_monitor_image(self.spec, n_rows, n_cols, gamma)
        planned = None
        if self.plan is not None:
            if self.plan.shape != (n_rows, n_cols):
                raise FormatError(
                    f"capture plan: its monitor images are {self.plan.n_cols}x{self.plan.n_rows}, "
                    f"the monitor has {n_cols}x{n_rows} pixels; make the plan for this monitor"
                )
            planned = self.plan.images(int(self.plan_index))
            if self.image_path is None:
                return planned
        img = read_image(self.image_path, channels=3)
        if tuple(img.shape[:2]) != (n_rows, n_cols):
            raise FormatError(
                f"monitor image {self.image_path}: expected the monitor's {n_cols}x{n_rows} pixels, "
                f"found {img.shape[1]}x{img.shape[0]}"
            )
        if planned is not None:
            bits = self.plan.bits or 16
            diff = float((img - planned).abs().max())
            if diff > 0.5 / (2**bits - 1):
                raise FormatError(
                    f"monitor image {self.image_path}: it is not the image of its frame's pattern "
                    f"{self.pattern} (differs by up to {diff:.3f}); the plan folder's monitor "
                    "images do not match its capture.json (rewrite the plan with "
                    "'torchrecon patterns')"
                )
        return img


def _safe_name(spec: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in spec)


def monitor_frames_from_specs(specs: Sequence[str], encoding: str) -> list[MonitorFrame]:
    """Turn ``--patterns`` arguments into monitor frames.

    Each spec is a named image, an image file, or a plan folder / ``capture.json`` written by
    ``torchrecon patterns`` (which must then be the only spec).
    """
    if not specs:
        raise FormatError(
            "patterns: expected at least one monitor image (e.g. black white checker:32)"
        )
    suffix = frame_suffix(encoding)
    frames: list[MonitorFrame] = []
    for spec in specs:
        path = Path(spec)
        if path.is_dir() or path.name == MANIFEST_NAME:
            if len(specs) != 1:
                raise FormatError(
                    f"patterns: a plan folder ({spec}) must be the only --patterns argument"
                )
            return monitor_frames_from_plan(path)
        if is_named(spec):
            name = _safe_name(spec)
            frames.append(
                MonitorFrame(
                    name=name,
                    file=f"frames/{len(frames):04d}_{name}{suffix}",
                    pattern={"kind": "named", "spec": spec},
                    spec=spec,
                    monitor_image=f"monitor/{len(frames):04d}_{name}.png",
                )
            )
        elif path.suffix.lower() in (".png", ".npy", ".exr", ".jpg", ".jpeg", ".tif", ".tiff"):
            if not path.is_file():
                raise FormatError(f"patterns: expected an image file at {path}, found none")
            name = _safe_name(path.stem)
            frames.append(
                MonitorFrame(
                    name=name,
                    file=f"frames/{len(frames):04d}_{name}{suffix}",
                    pattern={"kind": "image", "source": path.name},
                    image_path=path,
                    monitor_image=f"monitor/{len(frames):04d}_{name}{path.suffix.lower()}",
                )
            )
        else:
            named_monitor_image(spec, 1, 1)  # raises the one-line error listing what is allowed
    return frames


def monitor_frames_from_plan(path: Path) -> list[MonitorFrame]:
    """Monitor frames of a capture plan folder (``torchrecon patterns --out PLAN``).

    A frame of the plan's own patterns (black, white, grey, row, column) is rendered from the
    plan when it has no ``monitor_image``, and checked against it when it has one; a frame of
    another kind needs its ``monitor_image`` file."""
    root = path if path.is_dir() else path.parent
    where = str(root / MANIFEST_NAME)
    plan = CaptureManifest.load(root)
    images = None
    if plan.patterns is not None and plan.patterns.get("scheme") == PLAN_SCHEME:
        images = PlanImages.from_manifest(plan, where)
    out = []
    for i, f in enumerate(plan.frames):
        renders = images is not None and images.renders(i)
        src = None
        if f.monitor_image is not None:
            src = root / f.monitor_image
            if not src.is_file():
                raise FormatError(
                    f"{where}: frame {f.index}: monitor image {src} is missing"
                    + (
                        " (the plan defines it: drop the frame's monitor_image entry)"
                        if renders
                        else ""
                    )
                )
        elif not renders:
            raise FormatError(
                f"{where}: frame {f.index} has no monitor_image to show, and its pattern "
                f"{f.pattern} is none the plan can make"
            )
        out.append(
            MonitorFrame(
                name=Path(f.file).stem,
                file=f.file,
                pattern=f.pattern,
                image_path=src,
                monitor_image=f.monitor_image,
                camera=f.camera,
                monitor_position=f.monitor_position,
                turntable_angle=f.turntable_angle,
                plan=images if renders else None,
                plan_index=i if renders else None,
            )
        )
    return out


def plan_patterns_of(specs: Sequence[str]) -> dict | None:
    """The ``patterns`` section of the plan named by ``--patterns`` (None for named images)."""
    if len(specs) == 1:
        p = Path(specs[0])
        if p.is_dir() or p.name == MANIFEST_NAME:
            return CaptureManifest.load(p if p.is_dir() else p.parent).patterns
    return None


def render_monitor_images(trace, images: torch.Tensor, clip: bool = True) -> torch.Tensor:
    """Noise-free render of ``(T, n_rows, n_cols, 3)`` monitor images, using the line fast path
    when every image is constant along one monitor axis. ``clip=False`` leaves saturation to the
    caller (add noise first, then clip once, as a sensor does)."""
    if bool((images == images[:, :, :1, :]).all()):  # each row constant: a row pattern
        return trace.render_lines(images[:, :, 0, :], axis="row", clip=clip)
    if bool((images == images[:, :1, :, :]).all()):  # each column constant
        return trace.render_lines(images[:, 0, :, :], axis="col", clip=clip)
    return trace.render(images, clip=clip)


def frame_generator(seed: int, index: int, burst: int = 0) -> torch.Generator:
    """The generator of a frame's camera noise, a function of ``(seed, index, burst)`` only.

    ``burst`` numbers the extra exposures of an averaged burst (0 is the frame itself). The
    numbers are mixed by numpy's ``SeedSequence`` into a 32-bit state word (torch's CPU generator
    keeps 32 bits of a seed, so a plain arithmetic combination would collide).
    """
    import numpy as np

    words = [int(seed) & 0xFFFFFFFF, int(index) & 0xFFFFFFFF] + ([int(burst)] if burst else [])
    state = np.random.SeedSequence(words).generate_state(1)
    return torch.Generator().manual_seed(int(state[0]))


def store_monitor_images(
    out: Path, mframes: Sequence[MonitorFrame], load: Callable[[MonitorFrame], torch.Tensor]
) -> None:
    """Keep each shown monitor image with the capture at ``m.monitor_image`` (once each): image
    files are copied byte for byte, named images are rendered by ``load(m)`` to 16-bit PNG."""
    for m in mframes:
        if m.monitor_image is None or (out / m.monitor_image).exists():
            continue
        if m.image_path is not None:
            atomic_write_bytes(out / m.monitor_image, m.image_path.read_bytes())
        else:
            write_image(out / m.monitor_image, load(m), "png16")


def prepare_output(out: Path, overwrite: bool) -> None:
    """Refuse to write into an existing capture unless ``overwrite``; then clear it."""
    if out.exists() and not out.is_dir():
        raise TorchreconError(f"output {out}: expected a folder, found a file")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise TorchreconError(f"output {out} is not empty; pass --overwrite to replace it")
        for sub in ("frames", "monitor", GT_DIRNAME):
            shutil.rmtree(out / sub, ignore_errors=True)
        (out / MANIFEST_NAME).unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)


def assign_frames(
    mframes: Sequence[MonitorFrame], views: Sequence[tuple[int, int, float]]
) -> list[tuple[FrameRecord, MonitorFrame]]:
    """Number and name the frames of a capture: which monitor frame is taken in which view.

    ``views`` are ``(camera, monitor_position, turntable_angle)``. A list of monitor frames that
    names at most one view (named images, or a plan from ``torchrecon patterns``) is taken in
    every view; with several views each view's photographs go to a ``vNN/`` folder beside the
    planned file name. A plan whose frames name several views is taken literally: each frame
    only in its own view, under its own file name. Used by ``simulate`` and ``acquire`` alike,
    so both number and name frames identically.
    """
    planned = {
        (m.camera, m.monitor_position, m.turntable_angle) for m in mframes if m.camera is not None
    }
    literal = len(planned) > 1
    out: list[tuple[FrameRecord, MonitorFrame]] = []
    for v, (c, p, a) in enumerate(views):
        for m in mframes:
            if literal and (
                (m.camera, m.monitor_position) != (c, p)
                or abs(float(m.turntable_angle or 0.0) - a) > 1e-9
            ):
                continue
            file = (
                m.file
                if len(views) == 1 or literal
                else f"{Path(m.file).parent}/v{v:02d}/{Path(m.file).name}"
            )
            rec = FrameRecord(
                index=len(out),
                file=file,
                camera=c,
                monitor_position=p,
                turntable_angle=float(a),
                pattern=m.pattern,
                monitor_image=m.monitor_image,
            )
            out.append((rec, m))
    if not out:
        raise TorchreconError(
            f"the plan's views {sorted(planned)} and the selected views {list(views)} have no frame in common"
        )
    return out


def select_indices(values: Sequence[int] | None, n: int, what: str) -> list[int]:
    """The indices ``values`` into ``n`` things (None: all of them, ``0..n-1``), checked.

    Raises:
        TorchreconError: an index out of ``0..n-1``, in one line naming ``what``.
    """
    if values is None:
        return list(range(n))
    for v in values:
        if not 0 <= v < n:
            raise TorchreconError(f"{what}: expected indices in 0..{n - 1}, found {v}")
    return list(values)


def turntable_mesh(scene):
    """The ground-truth surface of a scene with a turntable: its transparent objects' meshes
    (``torchrecon.sim.shapes.shape_mesh``) as one ``trimesh.Trimesh`` in the object frame
    (world at turntable angle 0, metres); ``None`` without a turntable, without objects, or when
    an object's shape has no mesh (a glass, a box)."""
    if scene.rig.turntable is None or not scene.objects:
        return None
    import trimesh

    from torchrecon.sim.shapes import shape_mesh

    meshes = [shape_mesh(ob.shape) for ob in scene.objects]
    if any(m is None for m in meshes):
        return None
    return meshes[0] if len(meshes) == 1 else trimesh.util.concatenate(meshes)


def simulate_capture(
    scene,
    out: str | os.PathLike,
    patterns: Sequence[str],
    cameras: Sequence[int] | None = None,
    monitor_positions: Sequence[int] | None = None,
    angles: Sequence[int] | None = None,
    encoding: str = "png16",
    seed: int = 0,
    noise_sigma: float | None = None,
    ground_truth: bool = True,
    overwrite: bool = False,
    batch: int = 8,
    progress: bool = True,
    footprints: str = "samples",
    max_supersample: int = 16,
    gap: float = 1.0,
) -> CaptureManifest:
    """Render ``scene`` under ``patterns`` into the capture folder ``out``.

    Args:
        scene: a virtual-lab ``Scene`` (``torchrecon.sim.load_scene``).
        out: the capture folder to write.
        patterns: ``--patterns`` specs (see :func:`monitor_frames_from_specs`).
        cameras, monitor_positions, angles: indices of the views to render (default: all the
            scene's cameras, monitor positions and turntable angles).
        encoding: frame encoding (``png16``, ``png8``, ``npy``).
        seed: camera-noise seed (per frame: :func:`frame_generator`).
        noise_sigma: camera noise (fraction of white); default the scene's.
        ground_truth: also write ``out/ground_truth/`` (with ``mesh.ply``, the objects' surface
            in the object frame, for a scene with a turntable: :func:`turntable_mesh`).
        overwrite: replace an existing capture in ``out``.
        batch: frames rendered at once (memory vs speed).
        footprints: ``"samples"`` renders the frames through the scene's fixed
            ``supersample ** 2`` rays per pixel (:meth:`Scene.trace`); ``"dense"`` through
            adaptively supersampled footprints (:meth:`Scene.trace_footprints`: a pixel is traced
            again with more rays while neighbouring samples land more than ``gap`` monitor pixels
            apart, up to ``max_supersample`` per side), so a pixel whose light spreads over tens
            of monitor lines is integrated over all of them, as a real lens does (the matting
            benchmark's captures; slower). The ground truth comes from :meth:`Scene.trace` either
            way.
        max_supersample, gap: the dense trace's limits (``footprints="dense"`` only).

    Returns:
        The manifest written to ``out/capture.json`` (written last: a crash leaves no manifest,
        so a half-written capture never loads).
    """
    out = Path(out)
    if footprints not in ("samples", "dense"):
        raise FormatError(f"footprints: expected 'samples' or 'dense', found {footprints!r}")
    rig = scene.rig
    monitor = rig.monitor
    mframes = monitor_frames_from_specs(patterns, encoding)
    plan_patterns = plan_patterns_of(patterns)
    sigma = float(scene.noise_sigma if noise_sigma is None else noise_sigma)
    angle_values = list(rig.turntable.angles) if rig.turntable is not None else [0.0]
    cam_idx = select_indices(cameras, rig.cameras.batch_size, "cameras")
    pos_idx = select_indices(monitor_positions, len(rig.monitor_positions), "monitor positions")
    ang_idx = select_indices(angles, len(angle_values), "turntable angles")
    views = [
        (c, p, float(angle_values[a])) for c, p, a in itertools.product(cam_idx, pos_idx, ang_idx)
    ]
    pairs = assign_frames(mframes, views)
    records = [rec for rec, _ in pairs]
    prepare_output(out, overwrite)
    jobs: dict[tuple[int, int, float], list[tuple[FrameRecord, MonitorFrame]]] = {}
    for rec, m in pairs:
        jobs.setdefault((rec.camera, rec.monitor_position, rec.turntable_angle), []).append(
            (rec, m)
        )

    store_monitor_images(
        out, mframes, lambda m: m.load(monitor.n_rows, monitor.n_cols, monitor.gamma)
    )

    gt_views: list[GroundTruthView] = []
    bar = tqdm(total=len(records), desc="simulate", unit="frame", disable=not progress)
    for (c, p, angle), todo in jobs.items():
        trace = scene.trace(camera=c, monitor_position=p, turntable_angle=angle)
        if ground_truth:
            gt_views.append(GroundTruthView(c, p, angle, trace.as_dict(), {}))
        if footprints == "dense":
            trace = scene.trace_footprints(
                camera=c, monitor_position=p, turntable_angle=angle,
                max_supersample=int(max_supersample), gap=float(gap),
            )  # fmt: skip
        for start in range(0, len(todo), batch):
            chunk = todo[start : start + batch]
            images = torch.stack(
                [m.load(monitor.n_rows, monitor.n_cols, monitor.gamma) for _, m in chunk]
            )
            clean = render_monitor_images(trace, images.to(trace.weight.dtype), clip=False)
            for (rec, _), img in zip(chunk, clean):
                if sigma > 0:
                    noise = torch.randn(
                        img.shape, generator=frame_generator(seed, rec.index), dtype=img.dtype
                    )
                    img = img + sigma * noise
                write_frame(out, rec, img.clamp(0.0, 1.0), encoding)
                bar.update(1)
    bar.close()

    if ground_truth:
        save_ground_truth(out, scene.name, gt_views, turntable_mesh(scene))
    cameras_calib, monitor_calib, turntable_calib = rig_calibration(rig)
    manifest = CaptureManifest(
        cameras=cameras_calib,
        frames=records,
        monitor=monitor_calib,
        turntable=turntable_calib,
        patterns=plan_patterns,
        encoding=encoding,
        source="simulate",
        extra={
            "scene": scene.name,
            "seed": int(seed),
            "noise_sigma": sigma,
            **(
                {"footprints": "dense", "max_supersample": int(max_supersample), "gap": float(gap)}
                if footprints == "dense"
                else {}
            ),
        },  # fmt: skip
    )
    manifest.save(out)
    return manifest


__all__ = [
    "MonitorFrame",
    "monitor_frames_from_specs",
    "monitor_frames_from_plan",
    "simulate_capture",
    "frame_generator",
    "render_monitor_images",
    "plan_patterns_of",
    "prepare_output",
    "store_monitor_images",
    "assign_frames",
    "select_indices",
    "turntable_mesh",
]
