"""The report's sections of each stage, built from the stages' documented outputs.

- :func:`matting_section`: frames (a strip), rho, F, the screen-point flow field, composite next
  to the virtual lab's reference and the error image (when a reference is given).
- :func:`surface_section`: depth and normal error maps (when a ground truth is given), the IOR
  search curve, energy against iteration, the surfaces in the 3D viewer.
- :func:`tof_section`: the amplitude with the candidates, each candidate's six checks, the
  detected points in the 3D viewer.
- :func:`fullmodel_section`: the full model's meshes (hull, result, truth), previews, per-stage errors.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from torchrecon.report.html import Report, Section, grid_mesh
from torchrecon.report.images import colormap, flow_field, strip, to_rgb8, upscale


def _srgb(linear: torch.Tensor) -> torch.Tensor:
    return linear.clamp(0, 1) ** (1 / 2.2)


def matting_section(
    report: Report,
    matte: Any,
    frames: list[torch.Tensor] | None = None,
    composite: torch.Tensor | None = None,
    reference: torch.Tensor | None = None,
    direct: torch.Tensor | None = None,
    metrics: list[dict[str, Any]] | None = None,
    title: str = "Environment matting",
    accuracy: dict[str, tuple[list[float], list[float]]] | None = None,
) -> Section:
    """Add the matting section.

    Args:
        matte: a :class:`torchrecon.matting.Matte` (``rho``, ``F`` ``(H, W, C)``).
        frames: a few captured frames ``(H, W, C)`` for the strip.
        composite, reference: ``(H, W, C)`` the matte composited onto a background and the
            virtual lab's render of that background (the error image is their difference).
        direct: ``(H, W)`` bool pixels that see the monitor directly (flow reference).
        metrics: rows of the metrics table.
        accuracy: ``{label: (numbers of photographs, PSNR dB)}`` for the accuracy plot.
    """
    sec = report.section(
        title,
        "The matte says, per camera pixel, how much monitor light reaches it (rho), what reaches "
        "it from elsewhere (F) and which monitor point it sees through the glass; the flow field "
        "colours that point's displacement from the direct view (hue: direction, saturation: "
        "length). A composite onto a background the capture never showed tests it all at once.",
    )
    if frames:
        sec.image("frames", strip([to_rgb8(f) for f in frames]), "captured frames (a strip)")
    sec.image("rho", upscale(to_rgb8(_srgb(matte.rho.float()))), "rho (white minus black)")
    sec.image("F", upscale(to_rgb8(_srgb(matte.F.float() * 4))), "F, the ambient term (x4)")
    valid = matte.valid.all(-1)
    sp = matte.screen_points()
    sp = sp[..., 0, :] if sp.dim() == 4 else sp
    flow, mx = flow_field(sp, valid, direct)
    sec.image("flow", upscale(flow), f"screen-point flow (full colour at {mx:.1f} monitor px)")
    if composite is not None:
        sec.image("composite", upscale(to_rgb8(composite)), "composite onto an unseen background")
    if reference is not None:
        sec.image("reference", upscale(to_rgb8(reference)), "ground truth (virtual lab render)")
    if composite is not None and reference is not None:
        err = (composite.float() - reference.float()).abs().mean(-1)
        im, _, hi = colormap(err, vmin=0.0, cmap="inferno")
        sec.image("composite_error", upscale(im), f"|composite - truth|, 0 to {hi:.3f}")
    if accuracy:
        sec.plot(
            "accuracy_vs_images",
            accuracy,
            "photographs in the plan",
            "composite PSNR (dB)",
            "composite PSNR against the number of photographs (one plan per count, same scene)",
        )
    if metrics:
        sec.table("matting_metrics", metrics, "matting: figures of merit")
    return sec


def _angle_deg(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    c = (a * b).sum(-1).abs().clamp(max=1.0)
    return torch.rad2deg(torch.acos(c))


def surface_section(
    report: Report,
    result: Any,
    truth: list[dict[str, torch.Tensor]] | None = None,
    metrics: list[dict[str, Any]] | None = None,
    title: str = "Two-surface reconstruction (PNC)",
) -> Section:
    """Add the surface section.

    Args:
        result: a :class:`torchrecon.surface.SurfaceResult` (``depth (V, H, W)`` ...).
        truth: per view ``{"depth": (H, W), "normal": (H, W, 3), "valid": (H, W)}`` in the
            result's frames (the virtual lab's), for the error maps.
        metrics: rows of the metrics table.
    """
    sec = report.section(
        title,
        "Front and back surfaces and the refractive index from a front and a back view, each "
        "with the monitor at two positions (position-normal consistency). Error maps against "
        "the virtual lab's ground truth; grey: no estimate.",
    )
    names = ("front view", "back view")
    for v in range(result.depth.shape[0]):
        ok = result.valid[v]
        im, lo, hi = colormap(result.depth[v], ok, cmap="viridis")
        sec.image(f"depth_{v}", upscale(im), f"{names[v]}: depth {lo:.3f} to {hi:.3f} m")
        if truth is not None:
            g = truth[v]
            m = ok & g["valid"]
            err = (result.depth[v].float() - g["depth"].float()).abs() * 1e3
            im, _, hi = colormap(err, m, vmin=0.0)
            sec.image(
                f"depth_error_{v}", upscale(im), f"{names[v]}: |depth error| 0 to {hi:.2f} mm"
            )
            ang = _angle_deg(result.pca_normals[v].float(), g["normal"].float())
            im, _, hi = colormap(ang, m, vmin=0.0)
            sec.image(
                f"normal_error_{v}", upscale(im), f"{names[v]}: normal error 0 to {hi:.2f} deg"
            )
    hist = result.history
    search = [h for h in hist if h.get("optimizer") == "search"]
    if search:
        sec.plot(
            "ior_search",
            {"search": ([h["ior"] for h in search], [h["energy"] for h in search])},
            "refractive index",
            "energy",
            "IOR search: the index and energy after each round",
            logy=True,
        )
    steps = [h for h in hist if h.get("optimizer") != "search"]
    if steps:
        series: dict[str, tuple[list[float], list[float]]] = {}
        for k, h in enumerate(steps):
            lab = f"level {h['level']} ({h['optimizer']})"
            series.setdefault(lab, ([], []))
            series[lab][0].append(k)
            series[lab][1].append(h["energy"])
        sec.plot(
            "energy", series, "iteration (recorded)", "energy", "energy against iteration", True
        )
        sec.plot(
            "ior_iter",
            {"ior": (list(range(len(steps))), [h["ior"] for h in steps])},
            "iteration (recorded)",
            "refractive index",
            "the index during the optimisation",
        )
    for v in range(result.depth.shape[0]):
        verts, faces = grid_mesh(result.points[v], result.valid[v])
        if faces.shape[0]:
            sec.mesh(f"mesh_{v}", verts, faces, f"{names[v]}: the surface facing it (drag, wheel)")
    P, N = result.point_cloud()
    sec.points("points", P, (N * 0.5 + 0.5), "both views' points, coloured by normal")
    if metrics:
        sec.table("surface_metrics", metrics, "surface: figures of merit")
    return sec


def tof_section(
    report: Report,
    frame: Any,
    result: Any,
    overlay_png: bytes | None = None,
    metrics: list[dict[str, Any]] | None = None,
    title: str = "ToF glass detection",
) -> Section:
    """Add the ToF section.

    Args:
        frame: the view-1 :class:`torchrecon.tof.ToFFrame` (``amplitude (H, W)``).
        result: its :class:`torchrecon.tof.DetectionResult`.
        overlay_png: the stage's ``overlay.png`` bytes (else the plain amplitude is shown).
        metrics: rows of the metrics table.
    """
    import cv2

    sec = report.section(
        title,
        "Dark candidates of the amplitude image matched into the second view and tested by the "
        "six inconsistency checks; green: transparent, red: opaque, grey: no match. Points are "
        "in the view-1 camera frame (x right, y down, z forward, metres).",
    )
    if overlay_png is not None:
        img = cv2.imdecode(np.frombuffer(overlay_png, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
        sec.image("tof_overlay", img, "view-1 amplitude with the candidates and cylinders")
    a = frame.amplitude.float()
    hi = float(torch.quantile(a.flatten(), 0.995)) or 1.0
    sec.image("tof_amplitude", upscale(to_rgb8((a / hi).clamp(0, 1))), "view-1 amplitude")
    rows = []
    for i, d in enumerate(result.detections):
        row: dict[str, Any] = {
            "#": i,
            "verdict": d.verdict,
            "stage": d.stage,
            "u, v (px)": f"{d.centroid_uv[0]:.0f}, {d.centroid_uv[1]:.0f}",
        }
        for name, c in d.scores_per_check.items():
            s = "n/a" if not math.isfinite(c.score) else f"{c.score:.3g}"
            row[name] = f"{'pass' if c.passed else 'FAIL'} {s} (thr {c.threshold:.3g})"
        rows.append(row)
    if rows:
        sec.table("tof_checks", rows, "every candidate's six checks (score, threshold)")
    pts = [d.points for d in result.transparent if d.points.numel()]
    if pts:
        P = torch.cat(pts).float()
        cols = torch.cat(
            [torch.tensor(c).expand(p.shape[0], 3) for p, c in zip(pts, _palette(len(pts)))]
        )
        sec.points("tof_points", P, cols, "transparent detections' points", camera_frame=True)
    if metrics:
        sec.table("tof_metrics", metrics, "ToF: figures of merit")
    return sec


def _palette(n: int) -> list[tuple[float, float, float]]:
    base = [(0.3, 0.9, 0.3), (0.3, 0.7, 1.0), (1.0, 0.7, 0.2), (0.9, 0.4, 0.9), (1.0, 1.0, 0.4)]
    return [base[i % len(base)] for i in range(n)]


def fullmodel_section(
    report: Report,
    result: Any = None,
    previews: list[np.ndarray] | None = None,
    truth: Any = None,
    metrics: list[dict[str, Any]] | None = None,
) -> Section:
    """Add the full-model section.

    Args:
        result: a :class:`torchrecon.fullmodel.FullModelResult` (its hull mesh, final mesh,
            per-stage records and per-round history); None leaves a marked place.
        previews: turntable preview images ``(H, W, 3)`` of the final mesh.
        truth: the ground-truth ``trimesh.Trimesh`` (object frame), shown beside the result.
        metrics: rows of the metrics table.
    """
    sec = report.section(
        "Full model from a turntable capture",
        "The visual hull of every view's silhouette, then the surface stage's points of the "
        "front/back pairs, consolidation, silhouette and refraction consistency, and a "
        "watertight mesh. Errors are to the virtual lab's true mesh.",
    )
    if result is None:
        sec.pending("the full-model stage was not run (demo --stages ... without fullmodel)")
        return sec
    if previews:
        sec.image("fullmodel_previews", strip(list(previews), height=160), "the final mesh, turned")
    sec.mesh("fullmodel_mesh", result.mesh.vertices, result.mesh.faces, "the final mesh")
    sec.mesh("fullmodel_hull", result.hull_mesh.vertices, result.hull_mesh.faces, "the visual hull")
    if truth is not None:
        sec.mesh("fullmodel_truth", truth.vertices, truth.faces, "ground truth")
    rows = []
    for st in result.stages:
        e = st.get("errors") or {}
        rows.append(
            {"stage": st["stage"], "seconds": st["seconds"], "Chamfer (mm)": e.get("chamfer_mm"),
             "Hausdorff (mm)": e.get("hausdorff_mm"),
             "normal consistency": e.get("normal_consistency"),
             "within 0.5 mm": e.get("within_tol")}
        )  # fmt: skip
        rows[-1] = {k: ("-" if v is None else v) for k, v in rows[-1].items()}
    sec.table("fullmodel_stages", rows, "per stage: time and the error to the true mesh")
    rounds = [
        (k + 1, h["errors"]["chamfer_mm"])
        for k, h in enumerate(result.history)
        if isinstance(h.get("errors"), dict) and "chamfer_mm" in h["errors"]
    ]
    if len(rounds) > 1:
        sec.plot(
            "fullmodel_rounds",
            {"Chamfer to the true mesh": ([r for r, _ in rounds], [c for _, c in rounds])},
            "round of the outer loop",
            "Chamfer (mm)",
            "the error after each round of consolidation, silhouette and refraction",
        )
    if metrics:
        sec.table("fullmodel_metrics", metrics, "full model: figures of merit")
    return sec


def summary_section(report: Report, rows: list[dict[str, Any]], timing: str = "") -> Section:
    """The run's one table of figures of merit against the virtual lab's ground truth."""
    sec = report.section("Figures of merit", timing)
    sec.table("summary", rows, "every stage against the virtual lab's ground truth")
    return sec
