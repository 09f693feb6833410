"""torchrecon.report: a self-contained HTML run report (docs/report.md).

:class:`Report` collects sections of images, plots, tables and 3D items (three.js, vendored)
and writes one HTML file with an assets folder next to it; :mod:`.stages` builds each stage's
section from its documented outputs.
"""

from torchrecon.report.html import Report, Section, grid_mesh, versions
from torchrecon.report.stages import (
    fullmodel_section,
    matting_section,
    summary_section,
    surface_section,
    tof_section,
)

__all__ = [
    "Report",
    "Section",
    "grid_mesh",
    "versions",
    "matting_section",
    "surface_section",
    "tof_section",
    "fullmodel_section",
    "summary_section",
]
