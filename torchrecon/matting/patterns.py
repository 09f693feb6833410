"""Frequency (+ phase) coded monitor patterns for environment matting.

The pattern family of frequency-based environment matting (Zhu & Yang, PG 2004) with the phase
augmentation of the compressive-sensing version (ICCV 2015). W is assumed separable, so rows and
columns are coded separately. For one axis with ``n`` lines (rows or columns):

- the lines are split into ``k`` contiguous regions of ``m = ceil(n / k)`` lines;
- line ``l`` has frequency ``f_l = (l mod m) + 1`` (1..m) and phase ``phi_l = 2 pi p / k`` with
  ``p = l // m`` its region;
- at frame ``t`` (``0 <= t < N``, the period) line ``l`` emits the *linear* light

  ``B(l, t) = xi * (cos(2 pi f_l t / N + phi_l) + 1)``      (in units of the monitor's white).

``N`` must exceed ``2 m`` so that no frequency aliases onto another (``f`` and ``N - f`` are the
same cosine with the phase negated); the default is ``N = 2 m + 1``. Adjacent lines get adjacent
frequencies inside a region, so a pixel whose light comes from a few adjacent lines has a spectrum
made of a few adjacent bins, and the phase of a recovered bin says which region it came from.

Display values: a monitor emits ``brightness * value ** gamma``; :func:`to_display` inverts the
gamma (and quantises to the display's bit depth) so the emitted light is the intended linear
pattern, and :func:`emitted` gives the light a (quantised) display value really emits.

The formula is written once, in the capture layer (``torchrecon.capture.monitor_images``:
``line_cosines``, ``line_light``, ``to_display``), so that the capture layer renders a plan's
images without importing this stage; :class:`LineCode` and ``to_display`` here use it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from torchrecon.capture.monitor_images import line_cosines, line_light, to_display
from torchrecon.errors import FormatError
from torchrecon.shape_check import check_shape

AXES = ("row", "col")


@dataclass(frozen=True)
class LineCode:
    """The frequency/phase code of one monitor axis.

    Attributes:
        n: number of lines (monitor rows for ``axis="row"``, columns for ``"col"``).
        regions: ``k``, the number of phase regions (1 = no phase augmentation).
        period: ``N``, the number of distinct frames of a full period (> 2 * ceil(n / k)).
        xi: pattern amplitude; the emitted light is in ``[0, 2 xi]`` (``xi <= 0.5``).
    """

    n: int
    regions: int = 1
    period: int | None = None
    xi: float = 0.5

    def __post_init__(self) -> None:
        if int(self.n) < 1:
            raise FormatError(f"LineCode: expected n >= 1 lines, found {self.n}")
        if int(self.regions) < 1 or int(self.regions) > int(self.n):
            raise FormatError(
                f"LineCode: expected 1 <= regions <= n={self.n}, found regions={self.regions}"
            )
        if not (0.0 < float(self.xi) <= 0.5):
            raise FormatError(f"LineCode: expected 0 < xi <= 0.5, found xi={self.xi}")
        m = self.lines_per_region
        if self.period is None:
            object.__setattr__(self, "period", 2 * m + 1)
        if int(self.period) <= 2 * m:
            raise FormatError(
                f"LineCode: expected period > 2 * ceil(n / regions) = {2 * m} (no aliasing), "
                f"found period={self.period}"
            )

    @property
    def lines_per_region(self) -> int:
        """``m = ceil(n / k)``, also the highest frequency."""
        return -(-int(self.n) // int(self.regions))

    @property
    def phases(self) -> torch.Tensor:
        """``(k,)`` float64 region phases ``2 pi p / k``."""
        return torch.arange(self.regions, dtype=torch.float64) * (2 * math.pi / self.regions)

    def frequency(self, device=None) -> torch.Tensor:
        """``(n,)`` long: frequency of every line (1..m)."""
        lines = torch.arange(self.n, device=device)
        return lines % self.lines_per_region + 1

    def region(self, device=None) -> torch.Tensor:
        """``(n,)`` long: phase region of every line (0..k-1)."""
        return torch.arange(self.n, device=device) // self.lines_per_region

    def phase(self, dtype=torch.float64, device=None) -> torch.Tensor:
        """``(n,)``: phase of every line in radians."""
        return self.region(device).to(dtype) * (2 * math.pi / self.regions)

    def line_of(self, freq: torch.Tensor, region: torch.Tensor) -> torch.Tensor:
        """Line index from a frequency (1..m) and a region (0..k-1); ``-1`` where no such line."""
        line = region * self.lines_per_region + (freq - 1)
        ok = (freq >= 1) & (freq <= self.lines_per_region) & (line < self.n) & (line >= 0)
        return torch.where(ok, line, torch.full_like(line, -1))

    def atoms(self, t: torch.Tensor, dtype=torch.float32) -> torch.Tensor:
        """The zero-mean dictionary ``A[j, l] = cos(2 pi f_l t_j / N + phi_l)``.

        Args:
            t: ``(M,)`` integer frame ids in ``[0, N)``.

        Returns:
            ``(M, n)`` in ``dtype`` on ``t``'s device.
        """
        check_shape(t, "M", "t")
        return line_cosines(self.n, self.regions, self.period, t).to(dtype)

    def values(self, t: torch.Tensor, dtype=torch.float32) -> torch.Tensor:
        """Linear light of every line at frames ``t``: ``(M,) -> (M, n)`` in ``[0, 2 xi]``."""
        return line_light(self.n, self.regions, self.period, self.xi, t, dtype)

    def to_json(self) -> dict:
        return {"n": int(self.n), "regions": int(self.regions), "period": int(self.period)}


def emitted(display: torch.Tensor, gamma: float) -> torch.Tensor:
    """Linear light (units of white) a display value emits: ``(*) -> (*)``, ``value ** gamma``."""
    return display.clamp(0.0, 1.0) ** float(gamma)


__all__ = ["AXES", "LineCode", "to_display", "emitted"]
