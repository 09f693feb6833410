"""A full-screen Tk window as the monitor: ``tk:SCREEN``.

``tk:1`` covers screen 1 as listed by ``xrandr --listmonitors`` (X11); ``tk:0`` (or ``tk:``)
the first. Where xrandr is not there, or to be explicit, give the screen's rectangle:
``tk:?x=1920&y=0&width=1920&height=1080``. Other options: ``timeout`` (seconds to wait for the
window to be mapped and drawn), ``display`` (an X display name such as ``:1``).

Images must have exactly the screen's pixel count (one image pixel = one monitor pixel: no
scaling, which would blur the patterns); they are sent as 8-bit (monitors are 8-bit).
:meth:`TkDisplay.show` returns after Tk has drawn the image and the X server has processed the
request (``update_idletasks`` + ``update``), plus ``frames`` refresh periods (``frames=2`` at
``hz=60`` by default) so the panel has scanned it out.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import time

import numpy as np
import torch

from torchrecon.devices.base import DeviceContext, DeviceURI, DisplayBase, wait_until
from torchrecon.errors import DeviceError
from torchrecon.shape_check import check_shape

_MON = re.compile(r"^\s*(\d+):\s+\S+\s+(\d+)/\d+x(\d+)/\d+\+(\d+)\+(\d+)")


def list_screens(timeout_s: float = 5.0) -> list[tuple[int, int, int, int]]:
    """``(x, y, width, height)`` of each screen from ``xrandr --listmonitors`` ([] without it)."""
    exe = shutil.which("xrandr")
    if exe is None:
        return []
    try:
        text = subprocess.run(
            [exe, "--listmonitors"], capture_output=True, text=True, timeout=timeout_s, check=False
        ).stdout
    except (OSError, subprocess.TimeoutExpired):
        return []
    return parse_xrandr_monitors(text)


def parse_xrandr_monitors(text: str) -> list[tuple[int, int, int, int]]:
    """Parse ``xrandr --listmonitors`` output into ``(x, y, width, height)`` per screen."""
    out = []
    for line in text.splitlines():
        m = _MON.match(line)
        if m:
            _, w, h, x, y = (int(g) for g in m.groups())
            out.append((x, y, w, h))
    return out


def image_to_ppm(image: torch.Tensor) -> bytes:
    """``(H, W, 3)`` display values in [0, 1] -> binary PPM (8 bits) for ``tk.PhotoImage``."""
    check_shape(image, "H W 3", "monitor image")
    arr = (
        (image.detach().to("cpu", torch.float32).clamp(0, 1) * 255.0)
        .round()
        .to(torch.uint8)
        .numpy()
    )
    h, w, _ = arr.shape
    return f"P6 {w} {h} 255\n".encode() + np.ascontiguousarray(arr).tobytes()


class TkDisplay(DisplayBase):
    """A borderless, always-on-top Tk window covering one screen."""

    def __init__(
        self,
        screen: int = 0,
        rect: tuple[int, int, int, int] | None = None,
        timeout_s: float = 10.0,
        frames: int = 2,
        hz: float = 60.0,
        display: str | None = None,
    ):
        try:
            import tkinter as tk
        except ImportError:
            raise DeviceError(
                "display tk: tkinter is not installed (Debian/Ubuntu: sudo apt install python3-tk)"
            ) from None
        if display is None and not os.environ.get("DISPLAY"):
            raise DeviceError(
                "display tk: no X display (DISPLAY is not set); run on the rig's desktop, "
                "or use --display files:DIR with an external player"
            )
        self.name = f"tk:{screen}"
        self.timeout_s = float(timeout_s)
        self.pause = max(0, int(frames)) / float(hz)
        if rect is None:
            screens = list_screens()
            if screens:
                if not 0 <= screen < len(screens):
                    raise DeviceError(
                        f"display tk:{screen}: expected a screen in 0..{len(screens) - 1} (xrandr lists {len(screens)})"
                    )
                rect = screens[screen]
        try:
            self.root = tk.Tk(screenName=display)
        except tk.TclError as exc:
            raise DeviceError(f"display tk:{screen}: cannot open the X display ({exc})") from None
        if rect is None:
            if screen != 0:
                raise DeviceError(
                    f"display tk:{screen}: xrandr is not available to find screen {screen}; "
                    "give tk:?x=X&y=Y&width=W&height=H"
                )
            rect = (0, 0, self.root.winfo_screenwidth(), self.root.winfo_screenheight())
        self.rect = rect
        x, y, w, h = rect
        self.root.overrideredirect(True)
        self.root.geometry(f"{w}x{h}+{x}+{y}")
        self.root.configure(background="black", cursor="none")
        self.root.attributes("-topmost", True)
        self.label = tk.Label(self.root, borderwidth=0, highlightthickness=0, background="black")
        self.label.pack(fill="both", expand=True)
        self._tk = tk
        self._photo = None
        self.root.update()
        wait_until(
            lambda: (self.root.update(), bool(self.root.winfo_ismapped()))[1],
            self.timeout_s,
            f"display {self.name}",
            "is a window manager or screen locker hiding the window?",
        )

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.rect[3]), int(self.rect[2])

    def show(self, image: torch.Tensor, timeout_s: float | None = None) -> None:
        n_rows, n_cols = self.shape
        check_shape(image, f"{n_rows} {n_cols} 3", f"monitor image for {self.name}")
        photo = self._tk.PhotoImage(data=image_to_ppm(image), format="PPM")
        self.label.configure(image=photo)
        self._photo = photo  # keep a reference, or Tk drops the image
        t = self.timeout_s if timeout_s is None else float(timeout_s)
        end = time.monotonic() + t
        self.root.update_idletasks()
        self.root.update()
        if time.monotonic() > end:
            raise DeviceError(f"display {self.name}: drawing took longer than {t:g} s")
        if self.pause > 0:
            time.sleep(self.pause)

    def close(self) -> None:
        if getattr(self, "root", None) is not None:
            try:
                self.root.destroy()
            except Exception:
                pass
            self.root = None


def open_display(uri: DeviceURI, context: DeviceContext) -> TkDisplay:
    uri.check_options(("x", "y", "width", "height", "timeout", "frames", "hz", "display"))
    target = uri.target.strip() or "0"
    if not target.isdigit():
        raise DeviceError(f"display {uri.text!r}: expected tk:SCREEN with a screen number")
    keys = ("x", "y", "width", "height")
    given = [k for k in keys if k in uri.options]
    rect = None
    if given:
        if len(given) != 4:
            raise DeviceError(
                f"display {uri.text!r}: give all of x, y, width, height, found {given}"
            )
        rect = tuple(uri.get(k, 0, int) for k in keys)
    return TkDisplay(
        int(target),
        rect=rect,
        timeout_s=uri.get("timeout", context.timeout_s, float),
        frames=uri.get("frames", 2, int),
        hz=uri.get("hz", 60.0, float),
        display=uri.get("display", None),
    )


__all__ = ["TkDisplay", "list_screens", "parse_xrandr_monitors", "image_to_ppm", "open_display"]
