"""The settings of matte extraction: one documented place for every default.

:class:`MattingConfig` is read by :func:`~torchrecon.matting.matte.extract_matte_from_frames`,
:func:`~torchrecon.matting.matte.extract_matte` and ``torchrecon matte`` (``--config`` YAML,
``--set key=value`` and its flags); the solvers' keyword defaults are taken from it too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal

from torchrecon.config import Settings, setting

SOLVER_NAMES = ("cs", "greedy", "fista", "dft")


@dataclass
class MattingConfig(Settings):
    """How a matte is solved from its frames (docs/matting.md)."""

    settings_format: ClassVar[str | None] = "torchrecon.matting_config"

    solver: Literal["cs", "greedy", "fista", "dft"] = setting(
        "cs",
        "cs/greedy: greedy group-sparse; fista: L1 by FISTA (slow); dft: full-sampling baseline "
        "(needs every frame of a period)",
        choices=SOLVER_NAMES,
    )
    width: int = setting(5, "adjacent lines per group window", min=1)
    groups: int = setting(2, "windows per pixel-channel", min=1)
    max_width: int = setting(
        1,
        "a window whose pixel's residual stays high grows (while it lowers the residual) up to "
        "this many lines, as `width` boxes of adjacent lines; <= width: no growth",
        min=1,
        max=4096,
    )
    slots: int = setting(
        1, "boxes of adjacent lines per window once it has grown (at least width)", min=1, max=64
    )
    spread: float = setting(
        2.5,
        "pixels whose residual (camera units) stays above this times the median are refitted "
        "over all lines (light spread over tens of lines) and stored as boxes; 0: off "
        "(docs/matting.md)",
        min=0,
    )
    spread_iters: int = setting(50, "spread: iterations of the all-lines fit", min=1, max=10000)
    spread_smooth: float = setting(
        0.0, "spread: second-difference penalty on the per-line weights", min=0
    )
    spread_init: Literal["box", "trapezoid", "sloped", "windows"] = setting(
        "sloped",
        "spread: the all-lines fit starts from the best single box of adjacent lines (box), "
        "the best trapezoid (two boxes convolved: a slanted streak's marginal), the best "
        "trapezoid with a linear tilt (sloped) or the windowed fit (windows)",
        choices=("box", "trapezoid", "sloped", "windows"),
    )
    spread_share: Literal["none", "joint", "support"] = setting(
        "joint",
        "spread: none fits each colour channel on its own; joint one footprint for the pixel's "
        "channels; support each channel on the lines of the joint footprint",
        choices=("none", "joint", "support"),
    )
    top_k: int | None = setting(None, "lines kept per pixel-channel (None: width * groups)", min=1)
    accept: float = setting(
        50.0,
        "a further window is kept only if it lowers the residual energy by more than this many "
        "noise variances",
        min=0,
    )
    min_mass: float = setting(
        0.05, "... and carries at least this fraction of the pixel's total weight", min=0, max=1
    )
    lam: float = setting(0.05, "fista: relative L1 weight", min=0)
    iters: int = setting(150, "fista: iterations", min=1)
    dark_threshold: float = setting(
        0.03, "pixel-channels with white - black below this are flagged dark (weights 0)", min=0
    )
    saturation: float = setting(
        0.998, "a pixel-channel reaching this level in any frame is flagged saturated", gt=0
    )
    residual_factor: float = setting(
        6.0, "flag residuals above max(residual_floor, residual_factor * median)", min=0
    )
    residual_floor: float = setting(0.01, "lowest residual limit (linear camera units)", min=0)
    refit: bool = setting(
        True, "re-estimate F and rho from all frames where the sparse model explains them"
    )
    refit_gate: float = setting(
        1.3, "refit only where the residual is at most this times the median", min=0
    )
    chunk: int = setting(49152, "pixel-channels per solver chunk (bounded memory)", min=1)


DEFAULTS = MattingConfig()

__all__ = ["MattingConfig", "DEFAULTS", "SOLVER_NAMES"]
