"""The seeded capture plan: which monitor images are shown, in which order.

A plan for an ``n_rows x n_cols`` monitor and a budget of ``M`` photographs is

1. one all-black frame (gives ``F``), one all-white frame (gives ``F + rho``),
2. optionally ``G`` grey-ramp frames (to check the monitor gamma),
3. ``M_row`` row-coded frames: the frame ids ``Omega_row``, a seeded random subset of the
   ``N_row`` frames of a full period (compressive sensing), then ``M_col`` column-coded frames
   ``Omega_col`` likewise; ``M_row + M_col = M - 2 - G`` (rows get the odd one).

With ``full=True`` every frame of both periods is shown (the DFT baseline). The whole plan -- the
scheme, its parameters, the seed and Omega -- is written into ``capture.json`` (``patterns``
field, :meth:`CapturePlan.to_json`) and each frame's ``pattern`` field names what it showed, so a
capture can be solved without outside knowledge. Field by field: docs/formats-matting.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch

from torchrecon.config import Settings, check_header, setting
from torchrecon.errors import FormatError
from torchrecon.matting.patterns import AXES, LineCode, to_display

SCHEME = "frequency-phase"
PLAN_VERSION = 1


@dataclass
class LineCodeFile(Settings):
    """One axis of the ``patterns`` field of capture.json (see :class:`LineCode`)."""

    regions: int = setting(doc="phase regions k of the axis", min=1)
    period: int = setting(doc="frames N of a full period", min=1)
    n: int | None = setting(None, "monitor lines of the axis (informative)", min=1)


@dataclass
class PlanFile(Settings):
    """The fields of the ``patterns`` field of capture.json besides ``scheme`` and ``version``
    (docs/formats-matting.md); unknown fields (a typo'd ``seeed``) are refused."""

    n_rows: int = setting(doc="monitor rows", min=1)
    n_cols: int = setting(doc="monitor columns", min=1)
    xi: float = setting(doc="pattern amplitude", gt=0)
    row: LineCodeFile = setting(doc="the row code")
    col: LineCodeFile = setting(doc="the column code")
    omega_row: list[int] = setting(doc="captured row frame ids (Omega), in capture order")
    omega_col: list[int] = setting(doc="captured column frame ids")
    seed: int | None = setting(None, "seed of the random frame subsets (None: full plan)")
    gray_levels: list[float] = setting(doc="grey-ramp display values", default_factory=list)
    n_images: int | None = setting(None, "photographs of the plan (informative)", min=1)
    display: dict[str, Any] | None = setting(
        None, "how the monitor images were written: bits, gamma, precompensated"
    )


@dataclass
class CapturePlan:
    """A complete, seeded frame schedule.

    Attributes:
        n_rows, n_cols: monitor resolution.
        row, col: the :class:`LineCode` of each axis.
        xi: pattern amplitude (linear light in ``[0, 2 xi]``).
        seed: the seed Omega was drawn with (None for a full plan).
        omega_row, omega_col: ``(M_row,)``, ``(M_col,)`` long, the frame ids shown (sorted).
        gray_levels: display values of the grey-ramp frames.
        frames: one pattern dict per photograph, in capture order (see module doc).
    """

    n_rows: int
    n_cols: int
    row: LineCode
    col: LineCode
    xi: float
    seed: int | None
    omega_row: torch.Tensor
    omega_col: torch.Tensor
    gray_levels: list[float] = field(default_factory=list)
    frames: list[dict] = field(default_factory=list)

    def code(self, axis: str) -> LineCode:
        if axis not in AXES:
            raise FormatError(f"axis: expected 'row' or 'col', found {axis!r}")
        return self.row if axis == "row" else self.col

    def omega(self, axis: str) -> torch.Tensor:
        self.code(axis)
        return self.omega_row if axis == "row" else self.omega_col

    @property
    def n_images(self) -> int:
        return len(self.frames)

    @property
    def measurement_cost(self) -> float:
        """Images / unknowns, the paper's figure of merit: ``M / (n_rows + n_cols)``."""
        return self.n_images / float(self.n_rows + self.n_cols)

    # ------------------------------------------------------------ monitor images
    def linear_image(self, pattern: dict, dtype=torch.float32, device=None) -> torch.Tensor:
        """The intended linear light of one frame, ``(n_rows, n_cols, 3)`` in units of white."""
        kind = pattern.get("kind")
        shape = (self.n_rows, self.n_cols, 3)
        if kind == "black":
            return torch.zeros(shape, dtype=dtype, device=device)
        if kind == "white":
            return torch.ones(shape, dtype=dtype, device=device)
        if kind == "gray":
            # grey frames are defined by their DISPLAY value; return what a gamma-2.2 screen emits
            raise FormatError("gray frames are defined by display value; use display_image()")
        if kind in AXES:
            code = self.code(kind)
            t = torch.tensor([int(pattern["t"])], device=device)
            v = code.values(t, dtype)[0]
            if kind == "row":
                return v[:, None, None].expand(shape).contiguous()
            return v[None, :, None].expand(shape).contiguous()
        raise FormatError(f"pattern: unknown frame kind {kind!r}")

    def display_image(
        self, pattern: dict, gamma: float, bits: int | None = 8, dtype=torch.float32, device=None
    ) -> torch.Tensor:
        """Display values to show for one frame, ``(n_rows, n_cols, 3)`` in ``[0, 1]``.

        Pre-compensated for the monitor gamma (``value = linear ** (1 / gamma)``) and quantised
        to ``bits`` so that the monitor emits the intended linear pattern.
        """
        if pattern.get("kind") == "gray":
            lvl = float(pattern["level"])
            return torch.full((self.n_rows, self.n_cols, 3), lvl, dtype=dtype, device=device)
        return to_display(self.linear_image(pattern, dtype, device), gamma, bits)

    def line_values(self, axis: str, gamma: float | None = None, bits: int | None = None):
        """Per-frame line values of the coded frames of one axis: ``(M_axis, n, 3)``.

        Linear light when ``gamma`` is None, else the display values (for a renderer's fast path).
        """
        code = self.code(axis)
        v = code.values(self.omega(axis), torch.float32)[..., None].expand(-1, -1, 3)
        if gamma is not None:
            v = to_display(v, gamma, bits)
        return v.contiguous()

    # ------------------------------------------------------------ json
    def to_json(self) -> dict:
        """The ``patterns`` field of capture.json."""
        return {
            "scheme": SCHEME,
            "version": PLAN_VERSION,
            "n_rows": int(self.n_rows),
            "n_cols": int(self.n_cols),
            "xi": float(self.xi),
            "row": self.row.to_json(),
            "col": self.col.to_json(),
            "seed": self.seed,
            "omega_row": [int(x) for x in self.omega_row.tolist()],
            "omega_col": [int(x) for x in self.omega_col.tolist()],
            "gray_levels": [float(x) for x in self.gray_levels],
            "n_images": self.n_images,
        }

    @classmethod
    def from_json(
        cls, d: dict | None, frames: list[dict] | None = None, where: str = "patterns"
    ) -> CapturePlan:
        """Parse the ``patterns`` field; ``frames`` (the per-frame pattern dicts) default to the
        canonical order. Raises :class:`FormatError` on an unknown scheme or version."""
        if not isinstance(d, dict):
            raise FormatError(f"{where}: expected the pattern plan object, found {d!r}")
        check_header(d, SCHEME, PLAN_VERSION, where, "plan", format_key="scheme")
        f = PlanFile.from_dict(
            {k: v for k, v in d.items() if k not in ("scheme", "version")}, where
        )
        n_rows, n_cols, xi = f.n_rows, f.n_cols, f.xi
        row = LineCode(n_rows, f.row.regions, f.row.period, xi)
        col = LineCode(n_cols, f.col.regions, f.col.period, xi)
        om_r = torch.tensor(f.omega_row, dtype=torch.long)
        om_c = torch.tensor(f.omega_col, dtype=torch.long)
        gray, seed = list(f.gray_levels), f.seed
        for name, om, code in (("omega_row", om_r, row), ("omega_col", om_c, col)):
            if om.numel() and (int(om.min()) < 0 or int(om.max()) >= code.period):
                raise FormatError(
                    f"{where}.{name}: expected frame ids in [0, {code.period}), found "
                    f"{int(om.min())}..{int(om.max())}"
                )
            if om.unique().numel() != om.numel():
                raise FormatError(f"{where}.{name}: frame ids repeat")
        plan = cls(n_rows, n_cols, row, col, xi, seed, om_r, om_c, gray, [])
        plan.frames = frames if frames is not None else plan.canonical_frames()
        return plan

    def canonical_frames(self) -> list[dict]:
        out: list[dict] = [{"kind": "black"}, {"kind": "white"}]
        out += [{"kind": "gray", "level": float(v)} for v in self.gray_levels]
        out += [{"kind": "row", "t": int(t)} for t in self.omega_row.tolist()]
        out += [{"kind": "col", "t": int(t)} for t in self.omega_col.tolist()]
        return out


def make_plan(
    n_rows: int,
    n_cols: int,
    n_images: int | None = None,
    *,
    regions: int = 4,
    xi: float = 0.5,
    seed: int = 0,
    full: bool = False,
    n_gray: int = 0,
    period_row: int | None = None,
    period_col: int | None = None,
) -> CapturePlan:
    """Make a seeded capture plan.

    Args:
        n_rows, n_cols: monitor resolution.
        n_images: total photographs ``M`` (black, white and grey frames included); ignored with
            ``full``.
        regions: phase regions ``k`` per axis (1 = frequency only, no phase augmentation).
        xi: pattern amplitude.
        seed: seed of the random frame subsets Omega (same seed -> same plan).
        full: show every frame of both periods (the full-sampling DFT baseline).
        n_gray: number of grey-ramp frames (display values evenly spaced in (0, 1)).
        period_row, period_col: override the periods ``N`` (default ``2 ceil(n / k) + 1``).

    Returns:
        The :class:`CapturePlan`.
    """
    k_r, k_c = min(int(regions), int(n_rows)), min(int(regions), int(n_cols))
    row = LineCode(int(n_rows), k_r, period_row, xi)
    col = LineCode(int(n_cols), k_c, period_col, xi)
    gray = [(i + 1) / (n_gray + 1) for i in range(int(n_gray))]
    if full:
        om_r = torch.arange(row.period)
        om_c = torch.arange(col.period)
        seed_used = None
    else:
        if n_images is None:
            raise FormatError("make_plan: expected n_images (or full=True), found None")
        coded = int(n_images) - 2 - len(gray)
        if coded < 2:
            raise FormatError(
                f"make_plan: expected n_images >= {4 + len(gray)} (black, white, grey and at "
                f"least one row and one column frame), found {n_images}"
            )
        m_r, m_c = (coded + 1) // 2, coded // 2
        if m_r > row.period or m_c > col.period:
            raise FormatError(
                f"make_plan: {n_images} images need {m_r} row / {m_c} column frames but a full "
                f"period has only {row.period} / {col.period}; use full=True"
            )
        g = torch.Generator().manual_seed(int(seed))
        om_r = torch.randperm(row.period, generator=g)[:m_r].sort().values
        om_c = torch.randperm(col.period, generator=g)[:m_c].sort().values
        seed_used = int(seed)
    plan = CapturePlan(int(n_rows), int(n_cols), row, col, float(xi), seed_used, om_r, om_c, gray)
    plan.frames = plan.canonical_frames()
    return plan


def render_plan_frames(
    trace: Any,
    plan: CapturePlan,
    noise_sigma: float = 0.0,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The photographs of a plan's black, white and coded frames in the virtual lab, already
    sorted for :func:`~torchrecon.matting.matte.extract_matte_from_frames`, by the tracer's
    line fast path (``render_lines``: the coded images are constant along one axis).

    Args:
        trace: a virtual-lab trace of one view (``sim.tracer.TraceResult`` or
            ``FootprintTrace``) with monitor ``(n_rows, n_cols)`` = the plan's.
        plan: the capture plan (8-bit display values pre-compensated with the trace's monitor
            gamma; grey frames are not rendered).
        noise_sigma: camera noise std (fraction of white); generator: its random generator,
            drawn in the order black, white, row frames, column frames.

    Returns:
        ``black (H, W, C)``, ``white (H, W, C)``, ``rows (M_row, H, W, C)`` in
        ``plan.omega_row`` order, ``cols (M_col, H, W, C)`` in ``plan.omega_col`` order.
    """
    mon = trace.monitor
    blank = torch.zeros(1, mon.n_rows, 3)
    black = trace.render_lines(blank, "row", noise_sigma, generator)[0]
    white = trace.render_lines(blank + 1.0, "row", noise_sigma, generator)[0]
    rows = trace.render_lines(plan.line_values("row", mon.gamma, 8), "row", noise_sigma, generator)
    cols = trace.render_lines(plan.line_values("col", mon.gamma, 8), "col", noise_sigma, generator)
    return black, white, rows, cols


__all__ = [
    "SCHEME",
    "PLAN_VERSION",
    "CapturePlan",
    "PlanFile",
    "LineCodeFile",
    "make_plan",
    "render_plan_frames",
]
