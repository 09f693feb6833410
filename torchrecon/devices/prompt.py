"""Asking the person at the rig to do something (move the monitor, turn the table), with a timeout.

Imports only the error types, so the capture layer can default to it without importing a device
backend.
"""

from __future__ import annotations

import select
import sys

from torchrecon.errors import DeviceError


def ask_terminal(message: str, timeout_s: float | None = 600.0) -> str:
    """Print ``message`` and wait for a line on stdin, at most ``timeout_s`` seconds.

    Raises:
        DeviceError: nobody answered in time, or stdin is closed (not interactive).
    """
    print(f"{message} ", end="", file=sys.stderr, flush=True)
    stream = sys.stdin
    if stream is None or stream.closed:
        raise DeviceError(f"manual step: '{message}' needs a person at the terminal (stdin closed)")
    try:
        fileno = stream.fileno()
    except (OSError, ValueError, AttributeError):
        fileno = None
    if fileno is not None and timeout_s is not None:
        ready, _, _ = select.select([stream], [], [], float(timeout_s))
        if not ready:
            raise DeviceError(
                f"manual step: nobody pressed Enter within {timeout_s:g} s ({message})"
            )
    line = stream.readline()
    if line == "":
        raise DeviceError(f"manual step: '{message}' got end of input (run it from a terminal)")
    return line.strip()


__all__ = ["ask_terminal"]
