"""A serial turntable: ``serial:/dev/ttyUSB0?baud=115200&timeout=30``.

The controller (an Arduino with a stepper driver, say) speaks a line protocol: ASCII commands
ending in ``\\n``, one reply line per command. Angles are absolute, in degrees, in [0, 360).

========================  ===================================  ==============================
command                   reply                                meaning
========================  ===================================  ==============================
``PING``                  ``OK ...`` (any identification)      is it there?
``HOME``                  ``OK``                               find the home switch; angle 0
``MOVE <deg>``            ``OK <deg reached>``                 rotate, reply when stopped
``POS?``                  ``POS <deg>``                        current angle
(any)                     ``ERR <message>``                    refused (limit, bad value...)
========================  ===================================  ==============================

pyserial (``pip install pyserial``) is imported only when a serial turntable is opened; the
protocol logic is :class:`SerialTurntable` over any object with ``write(bytes)`` and
``readline() -> bytes`` (tests drive it with a fake port). Every reply is awaited at most
``timeout`` seconds (a full turn of a slow table may take a while: default 30).
"""

from __future__ import annotations

import math
import time
from typing import Any

from torchrecon.devices.base import DeviceContext, DeviceURI, TurntableBase
from torchrecon.errors import DeviceError


class SerialTurntable(TurntableBase):
    """The line protocol above over a port object (``write(bytes)``, ``readline() -> bytes``)."""

    def __init__(
        self, port: Any, name: str = "serial", timeout_s: float = 30.0, home: bool = False
    ):
        self.port = port
        self.name = name
        self.timeout_s = float(timeout_s)
        reply = self.command("PING", 5.0 if self.timeout_s > 5.0 else self.timeout_s)
        if not reply.startswith("OK"):
            raise DeviceError(f"turntable {name}: expected 'OK ...' to PING, found {reply!r}")
        if home:
            self.home()
        self._angle = self._position()

    def command(self, text: str, timeout_s: float | None = None) -> str:
        """Send one command line and return the reply line (``ERR`` replies raise)."""
        t = self.timeout_s if timeout_s is None else float(timeout_s)
        try:
            if hasattr(self.port, "reset_input_buffer"):
                self.port.reset_input_buffer()
            self.port.write((text + "\n").encode("ascii"))
            if hasattr(self.port, "flush"):
                self.port.flush()
        except OSError as exc:
            raise DeviceError(
                f"turntable {self.name}: write failed ({exc}); is it unplugged?"
            ) from None
        end = time.monotonic() + t
        buf = b""
        while True:
            try:
                chunk = self.port.readline()
            except OSError as exc:
                raise DeviceError(
                    f"turntable {self.name}: read failed ({exc}); is it unplugged?"
                ) from None
            buf += chunk or b""
            if buf.endswith(b"\n"):
                line = buf.decode("ascii", errors="replace").strip()
                if line:
                    break
                buf = b""
            if time.monotonic() >= end:
                raise DeviceError(
                    f"turntable {self.name}: no reply to {text!r} within {t:g} s; check the port, "
                    "the baud rate and that the controller runs the torchrecon protocol (docs/rig.md)"
                )
        if line.startswith("ERR"):
            raise DeviceError(
                f"turntable {self.name}: {text!r} refused: {line[3:].strip() or line}"
            )
        return line

    def _position(self) -> float:
        reply = self.command("POS?", min(self.timeout_s, 5.0))
        return math.radians(self._number(reply, "POS", "POS?"))

    def _number(self, reply: str, head: str, cmd: str) -> float:
        parts = reply.split()
        if len(parts) != 2 or parts[0] != head:
            raise DeviceError(
                f"turntable {self.name}: expected '{head} <degrees>' to {cmd}, found {reply!r}"
            )
        try:
            return float(parts[1])
        except ValueError:
            raise DeviceError(f"turntable {self.name}: expected a number in {reply!r}") from None

    def home(self) -> None:
        reply = self.command("HOME")
        if not reply.startswith("OK"):
            raise DeviceError(f"turntable {self.name}: expected 'OK' to HOME, found {reply!r}")
        self._angle = 0.0

    def rotate_to(self, angle: float, timeout_s: float | None = None) -> float:
        deg = math.degrees(angle) % 360.0
        reply = self.command(
            f"MOVE {deg:.4f}", timeout_s if timeout_s and timeout_s > self.timeout_s else None
        )
        reached = math.radians(self._number(reply, "OK", "MOVE"))
        # report the reached angle on the branch of the requested one
        self._angle = angle + math.remainder(reached - angle, 2 * math.pi)
        return self._angle

    def angle(self) -> float:
        return self._position()

    def close(self) -> None:
        if getattr(self, "port", None) is not None and hasattr(self.port, "close"):
            self.port.close()
            self.port = None


def open_turntable(uri: DeviceURI, context: DeviceContext) -> SerialTurntable:
    uri.check_options(("baud", "timeout", "home"))
    try:
        import serial
    except ImportError:
        raise DeviceError(
            f"turntable {uri.text!r}: the serial backend needs pyserial, which is not installed; "
            "pip install pyserial"
        ) from None
    if not uri.target:
        raise DeviceError(
            f"turntable {uri.text!r}: expected serial:PORT (e.g. serial:/dev/ttyUSB0)"
        )
    try:
        port = serial.Serial(uri.target, baudrate=uri.get("baud", 115200, int), timeout=0.1)
    except (serial.SerialException, OSError) as exc:
        raise DeviceError(
            f"turntable {uri.text!r}: cannot open {uri.target} ({str(exc).splitlines()[0]}); "
            "check the cable, 'ls /dev/ttyUSB* /dev/ttyACM*', and that your user is in the 'dialout' group"
        ) from None
    return SerialTurntable(
        port,
        name=uri.text,
        timeout_s=uri.get("timeout", 30.0, float),
        home=uri.get("home", False, bool),
    )


__all__ = ["SerialTurntable", "open_turntable"]
