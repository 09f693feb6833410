"""Surface views from a capture: each turntable view's ray correspondences from its two mattes
(one per monitor position) and the capture's calibration.

The capture (``capture.json``) gives the camera, the monitor and its positions, the turntable
axis and the views' angles (:func:`torchrecon.capture.format.view_angles`); the mattes give each
pixel's screen points. A view turned by ``angle`` is brought into the object frame by
``TurntableAxis.T_obj_world(angle)`` (docs/conventions.md). This lives in the surface stage
(not on ``Capture``) so that the capture layer never imports a stage.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from typing import Any

import torch

from torchrecon.capture.format import Capture, CaptureManifest, view_angles
from torchrecon.errors import FormatError
from torchrecon.geometry.cameras import PinholeCamera
from torchrecon.geometry.turntable import TurntableAxis
from torchrecon.surface.correspondences import RayCorrespondences

#: the axis assumed when a capture records none (the object then must not be turned)
DEFAULT_AXIS = ((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))


def _manifest(capture: Capture | CaptureManifest | str | os.PathLike) -> CaptureManifest:
    if isinstance(capture, CaptureManifest):
        return capture
    if isinstance(capture, Capture):
        return capture.manifest
    return CaptureManifest.load(capture)


def _check_recorded_view(matte: Any, angle: float, position: int, where: str) -> None:
    """A matte that records its view (``meta["view"]``, written by ``torchrecon matte``) must
    have been solved for this angle and monitor position."""
    rec = (getattr(matte, "meta", None) or {}).get("view")
    if not isinstance(rec, Mapping):
        return
    got_a, got_p = rec.get("turntable_angle"), rec.get("monitor_position")
    if got_a is not None and abs(float(got_a) - angle) > 1e-9:
        raise FormatError(
            f"{where}: the matte was solved for the view at {math.degrees(float(got_a)):.4g}deg, "
            f"expected the view at {math.degrees(angle):.4g}deg"
        )
    if got_p is not None and int(got_p) != position:
        raise FormatError(
            f"{where}: the matte was solved at monitor position {got_p}, expected {position}"
        )


def _check_request(
    man: CaptureManifest, where: str, views: list[int], camera: int, positions: tuple[int, int]
) -> list[float]:
    """The capture's view angles, after checking that it has the monitor positions, the camera
    and the views asked for."""
    if man.monitor is None or len(man.monitor.positions) <= max(positions):
        n = 0 if man.monitor is None else len(man.monitor.positions)
        raise FormatError(
            f"{where}: expected a monitor with positions {list(positions)} in capture.json, "
            f"found {n} position(s)"
        )
    if not 0 <= camera < len(man.cameras):
        raise FormatError(f"{where}: camera: expected 0..{len(man.cameras) - 1}, found {camera}")
    angles = view_angles(man.frames) or [0.0]
    for v in views:
        if not 0 <= v < len(angles):
            raise FormatError(
                f"{where}: view {v}: expected 0..{len(angles) - 1} (its views are at "
                f"{', '.join(f'{math.degrees(a):.4g}deg' for a in angles)})"
            )
    return angles


def correspondences_from_capture(
    capture: Capture | CaptureManifest | str | os.PathLike,
    mattes: Mapping[tuple[int, int], Any],
    views: Sequence[int] | None = None,
    *,
    camera: int = 0,
    positions: tuple[int, int] = (0, 1),
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
    **kwargs: Any,
) -> list[RayCorrespondences]:
    """The :class:`RayCorrespondences` of turntable views of a capture, in the object frame.

    Args:
        capture: a capture folder (or its ``capture.json``), an open ``Capture`` or a
            ``CaptureManifest``; it needs a monitor with both ``positions``.
        mattes: ``{(view, monitor_position): matte}``: for each view (an index into the
            capture's views, :func:`~torchrecon.capture.format.view_angles`) the mattes at the two
            ``positions``. A matte is anything :meth:`RayCorrespondences.from_mattes` takes
            (``screen_points() (H, W, C, 2)``, ``valid``); one that records its view in
            ``meta["view"]`` must match it.
        views: the views to build, in order (default: every view in ``mattes``, ascending).
        camera: index of the capture's camera that took the mattes.
        positions: the (near, far) monitor positions.
        dtype, device: of the correspondences.
        kwargs: passed to :meth:`RayCorrespondences.from_screen_points` (``min_baseline``,
            ``direct_tol``, ``max_gap``).

    Returns:
        one :class:`RayCorrespondences` per view (``H x W`` of the camera), with the view's
        ``turntable_angle`` and the axis in the object frame.

    Raises:
        FormatError: naming the capture and field: no monitor or too few positions, a camera
            or view out of range, a matte missing or solved for another view.
    """
    man = _manifest(capture)
    where = (
        "capture manifest"
        if isinstance(capture, CaptureManifest)
        else f"capture {getattr(capture, 'root', capture)}"
    )
    views = sorted({v for v, _ in mattes}) if views is None else list(views)
    angles = _check_request(man, where, views, camera, positions)
    cc = man.cameras[camera]
    cam = PinholeCamera(
        torch.as_tensor(cc.K, dtype=dtype, device=device),
        torch.as_tensor(cc.T_world_cam, dtype=dtype, device=device),
        cc.width,
        cc.height,
    )
    axis = man.turntable or TurntableAxis(*DEFAULT_AXIS)
    axis = axis.to(device=device, dtype=dtype)
    near, far = positions
    out = []
    for v in views:
        pair = []
        for p in (near, far):
            if (v, p) not in mattes:
                raise FormatError(f"{where}: expected a matte of view {v} at monitor position {p}")
            _check_recorded_view(mattes[(v, p)], angles[v], p, f"matte of view {v} position {p}")
            pair.append(mattes[(v, p)])
        out.append(
            RayCorrespondences.from_mattes(
                pair[0],
                pair[1],
                cam,
                man.monitor,
                man.monitor.positions[near],
                man.monitor.positions[far],
                T_obj_world=axis.T_obj_world(angles[v]),
                turntable_angle=angles[v],
                axis_point=axis.point,
                axis_dir=axis.dir,
                **kwargs,
            )
        )
    return out


__all__ = ["correspondences_from_capture"]
