"""A turntable turned by hand: ``manual:`` (``manual:?step=30`` suggests 30-degree steps).

``rotate_to`` prints "turn the table to X degrees and press Enter" and waits for Enter, at most
``timeout`` seconds (``manual:?timeout=600``, default 600): a person may be slow, but no wait is
endless. :func:`~torchrecon.devices.prompt.ask_terminal` is the prompt, also used by ``acquire`` when the monitor must be
moved by hand.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from torchrecon.devices.base import DeviceContext, DeviceURI, TurntableBase
from torchrecon.devices.prompt import ask_terminal
from torchrecon.errors import DeviceError


class ManualTurntable(TurntableBase):
    """Asks a person to turn the table; the angle reached is the one asked for."""

    def __init__(
        self,
        ask: Callable[[str, float | None], str] | None = None,
        timeout_s: float = 600.0,
        default_step_deg: float | None = None,
        tolerance_deg: float = 0.5,
    ):
        self.ask = ask or ask_terminal
        self.timeout_s = float(timeout_s)
        self.step = default_step_deg
        self.tolerance_deg = float(tolerance_deg)
        self.name = "manual:"
        self._angle = 0.0

    def rotate_to(self, angle: float, timeout_s: float | None = None) -> float:
        """Ask for ``angle``; the person presses Enter, or types the angle reached (degrees).
        An angle more than ``tolerance_deg`` off is asked for again (at most 3 times)."""
        deg = math.degrees(angle)
        message = (
            f"turn the turntable to {deg:.1f} degrees, then press Enter (or type the angle reached)"
        )
        for _ in range(3):
            answer = self.ask(message, self.timeout_s)
            reached = float(angle)
            if answer:
                try:
                    reached = math.radians(float(answer))
                except ValueError:
                    raise DeviceError(
                        f"turntable manual: expected Enter or an angle in degrees, found {answer!r}"
                    ) from None
            off = math.degrees(abs(math.remainder(reached - angle, 2 * math.pi)))
            if off <= self.tolerance_deg:
                self._angle = float(angle) + math.remainder(reached - angle, 2 * math.pi)
                return self._angle
            message = f"that is {off:.1f} degrees off; turn the turntable to {deg:.1f} degrees, then press Enter"
        raise DeviceError(f"turntable manual: {deg:.1f} degrees not reached after 3 tries")

    def default_angles(self) -> list[float] | None:
        if not self.step:
            return None
        n = max(1, int(round(360.0 / self.step)))
        return [2 * math.pi * i / n for i in range(n)]


def open_turntable(uri: DeviceURI, context: DeviceContext) -> ManualTurntable:
    uri.check_options(("timeout", "step"))
    return ManualTurntable(
        ask=context.ask,
        timeout_s=uri.get("timeout", 600.0, float),
        default_step_deg=uri.get("step", None, float),
    )


__all__ = ["ManualTurntable", "open_turntable"]
