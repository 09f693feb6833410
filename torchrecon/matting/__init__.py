"""torchrecon.matting: environment matting by compressive sensing (docs/matting.md).

Patterns and the seeded capture plan (:mod:`.patterns`, :mod:`.plan`), the greedy group-sparse
and FISTA solvers (:mod:`.solvers`), the full-sampling DFT baseline (:mod:`.dft`) and the
:class:`Matte` with extraction, compositing and screen points (:mod:`.matte`).
"""

from torchrecon.matting.config import MattingConfig
from torchrecon.matting.dft import dft_line_weights, solve_dft
from torchrecon.matting.matte import Matte, estimate_gamma, extract_matte, extract_matte_from_frames
from torchrecon.matting.patterns import LineCode, emitted, to_display
from torchrecon.matting.plan import CapturePlan, make_plan, render_plan_frames
from torchrecon.matting.solvers import (
    LineSolution,
    PartialDFT,
    nnls_small,
    solve_fista,
    solve_greedy,
)

__all__ = [
    "LineCode",
    "to_display",
    "emitted",
    "CapturePlan",
    "make_plan",
    "render_plan_frames",
    "LineSolution",
    "PartialDFT",
    "nnls_small",
    "solve_greedy",
    "solve_fista",
    "solve_dft",
    "dft_line_weights",
    "Matte",
    "MattingConfig",
    "extract_matte",
    "extract_matte_from_frames",
    "estimate_gamma",
]
