"""The surface stage's inputs from simulated mattes: a virtual-lab turntable scene seen from the
front and the back (turntable angles 0 and pi), each at two monitor positions, matted from a
capture plan's photographs and turned into :class:`RayCorrespondences`, with the traced surfaces
as ground truth.

This is the end-to-end path a lab follows (photographs -> four mattes -> two views'
correspondences -> PNC), without writing a capture folder: the photographs are the virtual lab's
line renders (:meth:`~torchrecon.sim.TraceResult.render_lines`) with the scene's camera noise.
The demo and the surface benchmark both use it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import torch

from torchrecon.matting import extract_matte_from_frames
from torchrecon.surface.correspondences import RayCorrespondences


@dataclass
class MattedViews:
    """What :func:`matted_views` returns.

    Attributes:
        views: the front and back :class:`RayCorrespondences` (float32), object frame.
        ground_truth: per view ``{"depth" (H, W), "normal" (H, W, 3) object frame,
            "valid" (H, W) bool}`` from the traced centre rays (two interfaces, no TIR).
        matte_seconds: time spent solving the four mattes.
    """

    views: list[RayCorrespondences]
    ground_truth: list[dict[str, torch.Tensor]] = field(default_factory=list)
    matte_seconds: float = 0.0


def matted_views(
    scene,
    plan,
    seed: int = 0,
    angles: tuple[float, float] = (0.0, math.pi),
    progress: Callable[[int], None] | None = None,
) -> MattedViews:
    """Front/back correspondences of ``scene`` from simulated, matted photographs of ``plan``.

    Args:
        scene: a virtual-lab :class:`~torchrecon.sim.Scene` with a turntable (its axis is used)
            and two monitor positions.
        plan: the :class:`~torchrecon.matting.plan.CapturePlan` photographed (8-bit display).
        seed: noise seed; view ``v``, monitor position ``k`` use ``seed * 100 + v * 10 + k``.
        angles: the front and back turntable angles (radians).
        progress: called with 1 after each matte.
    """
    tt = scene.rig.turntable
    axp = tt.axis_point.to(torch.float64)
    axd = tt.axis_dir.to(torch.float64)
    out = MattedViews([])
    for vi, a in enumerate(angles):
        T_obj_world = torch.linalg.inv(tt.transform(a, axp))
        mattes, trs = [], []
        for k in (0, 1):
            tr = scene.trace(0, k, a)
            gen = torch.Generator().manual_seed(seed * 100 + vi * 10 + k)
            blank = torch.zeros(1, tr.monitor.n_rows, 3)
            noise = scene.noise_sigma
            black = tr.render_lines(blank, "row", noise, gen)[0]
            white = tr.render_lines(blank + 1.0, "row", noise, gen)[0]
            rows = tr.render_lines(plan.line_values("row", tr.monitor.gamma, 8), "row", noise, gen)
            cols = tr.render_lines(plan.line_values("col", tr.monitor.gamma, 8), "col", noise, gen)
            t1 = time.perf_counter()
            mattes.append(
                extract_matte_from_frames(black, white, rows, cols, plan, gamma=tr.monitor.gamma)
            )
            out.matte_seconds += time.perf_counter() - t1
            del black, white, rows, cols
            trs.append(tr)
            if progress is not None:
                progress(1)
        cam = trs[0].camera.to(dtype=torch.float64)
        v = RayCorrespondences.from_mattes(
            mattes[0],
            mattes[1],
            cam,
            trs[0].monitor,
            trs[0].monitor.T_world_monitor,
            trs[1].monitor.T_world_monitor,
            T_obj_world=T_obj_world,
            turntable_angle=a,
            axis_point=axp,
            axis_dir=axd,
        )  # fmt: skip  (the silhouette comes from the mattes, as it would in a lab)
        out.views.append(v.to(dtype=torch.float32))
        g = trs[0]
        R = T_obj_world[:3, :3].to(torch.float32)
        out.ground_truth.append(
            {
                "depth": g.depth.float(),
                "normal": g.front_normal.float() @ R.T,
                "valid": g.hit & (g.n_interfaces == 2) & ~g.tir,
            }
        )
    return out


__all__ = ["MattedViews", "matted_views"]
