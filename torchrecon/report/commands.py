"""The ``--report`` of the stage commands: one HTML report next to a command's outputs.

Each function builds the stage's section from what the command made and writes
``report.html`` (plus ``report_assets/``) into ``out_dir``; it returns the HTML path.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from torchrecon.report.html import Report
from torchrecon.report.stages import (
    fullmodel_section,
    matting_section,
    surface_section,
    tof_section,
)


def write_matte_report(
    out_dir: str | os.PathLike,
    mattes: list[tuple[str, Any]],
    capture: Any,
    settings: dict[str, Any],
) -> Path:
    """``torchrecon matte --report``: one section per ``(label, Matte)``, with a strip of the
    capture's first frames (a :class:`torchrecon.capture.Capture`)."""
    rep = Report("torchrecon matte", f"capture {capture.root}")
    n = len(capture)
    frames = [capture.frame(i) for i in range(0, n, max(1, n // 6))][:6]
    for label, m in mattes:
        matting_section(rep, m, frames, title=f"Environment matte: {label}")
    return rep.write(Path(out_dir) / "report.html", settings)


def write_surface_report(out_dir: str | os.PathLike, result: Any, settings: dict[str, Any]) -> Path:
    """``torchrecon surface --report``: depth maps, the IOR search, energy, the 3D surfaces (no
    ground truth: the error maps need the virtual lab, see ``torchrecon demo --report``)."""
    rep = Report("torchrecon surface", f"ior {result.ior:.4f}, energy {result.energy:.4g}")
    surface_section(rep, result)
    return rep.write(Path(out_dir) / "report.html", settings)


def write_tof_report(
    out_dir: str | os.PathLike,
    frame: Any,
    result: Any,
    overlay_png: bytes | None,
    settings: dict[str, Any],
) -> Path:
    """``torchrecon tof --report``: the detections over the amplitude, the six checks, points."""
    rep = Report("torchrecon tof", f"{len(result.transparent)} transparent detections")
    tof_section(rep, frame, result, overlay_png)
    return rep.write(Path(out_dir) / "report.html", settings)


def write_fullmodel_report(
    out_dir: str | os.PathLike,
    result: Any,
    previews: list[Any],
    truth: Any,
    settings: dict[str, Any],
) -> Path:
    """``torchrecon fullmodel --report``: previews, the meshes in the 3D viewer (with the true
    mesh when there is one), per-stage errors and the error per round."""
    faces = len(result.mesh.faces)
    rep = Report("torchrecon fullmodel", f"{faces} faces, watertight {result.mesh.is_watertight}")
    fullmodel_section(rep, result, previews, truth)
    return rep.write(Path(out_dir) / "report.html", settings)
