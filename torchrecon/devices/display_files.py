"""A display that hands each monitor image to an external player: ``files:DIR``.

For monitors driven by another machine or program (a video wall, a phone, a web page). The
handshake, all files inside ``DIR`` and all written atomically:

1. torchrecon writes the image as ``show_NNNNN.png`` (8-bit by default, ``?bits=16``), then
   ``request.json`` = ``{"seq": N, "image": "show_NNNNN.png", "n_rows": R, "n_cols": C}``;
2. the player shows the image full-screen, pixel for pixel, and then writes the text ``N``
   into ``shown`` (e.g. ``echo N > DIR/shown.tmp && mv DIR/shown.tmp DIR/shown``);
3. torchrecon sees ``shown`` contain ``N`` and goes on; after ``timeout`` seconds (``?timeout=60``,
   default the session timeout) without it, :class:`~torchrecon.errors.DeviceError`.

For a frame of a capture plan the request also carries ``frame``, ``pattern`` and ``code`` (the
plan's ``n_rows``, ``n_cols``, ``xi``, ``row``/``col`` ``regions`` and ``period``, ``gamma``,
``bits``: with the formula of docs/formats-matting.md a player can draw the frame itself).

Options: ``rows``/``cols`` (the monitor's pixels, so named patterns can be drawn; otherwise a
plan's own image size is used), ``keep=0`` (delete each image once it was shown), ``poll``
(seconds between checks), ``images=0`` (write no PNG for a plan's frames: ``"image": null``,
the player draws it from ``pattern`` and ``code``). ``none:`` is a display that shows nothing (calibration photos).
"""

from __future__ import annotations

import time
from pathlib import Path

import torch

from torchrecon.devices.base import DeviceContext, DeviceURI, DisplayBase, wait_until
from torchrecon.errors import DeviceError
from torchrecon.fileio import atomic_write_json, write_image
from torchrecon.shape_check import check_shape


class FilesDisplay(DisplayBase):
    """Writes ``show_NNNNN.png`` + ``request.json``, waits for ``shown`` to say ``N``."""

    def __init__(
        self,
        root: str | Path,
        shape: tuple[int, int] | None = None,
        timeout_s: float = 10.0,
        bits: int = 8,
        keep: bool = True,
        poll_s: float = 0.02,
        sleep=time.sleep,
        images: bool = True,
    ):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        if bits not in (8, 16):
            raise DeviceError(f"display files:{root}: expected bits=8 or 16, found {bits}")
        self.name = f"files:{root}"
        self._shape = shape
        self.timeout_s = float(timeout_s)
        self.encoding = f"png{bits}"
        self.keep = keep
        self.images = bool(images)
        self.poll_s = float(poll_s)
        self._sleep = sleep
        self.seq = self._last_seq()
        self._prev: Path | None = None

    def _last_seq(self) -> int:
        # Never reuse a number a player may already have confirmed in an earlier session.
        nums = [
            int(p.stem.split("_")[1])
            for p in self.root.glob("show_*.png")
            if p.stem.split("_")[1].isdigit()
        ]
        shown = self._shown()
        return max([*nums, shown or 0], default=0)

    @property
    def shape(self) -> tuple[int, int] | None:
        return self._shape

    def _shown(self) -> int | None:
        try:
            text = (self.root / "shown").read_text().strip()
        except (FileNotFoundError, OSError):
            return None
        return int(text) if text.isdigit() else None

    def show(self, image: torch.Tensor, timeout_s: float | None = None) -> None:
        spec = "H W 3" if self._shape is None else f"{self._shape[0]} {self._shape[1]} 3"
        check_shape(image, spec, f"monitor image for {self.name}")
        self._request(image, (int(image.shape[0]), int(image.shape[1])), {}, timeout_s)

    def show_frame(self, plan, index: int, timeout_s: float | None = None) -> torch.Tensor:
        """Frame ``index`` of a capture plan: the request also says the frame, its pattern and
        the plan's code (``frame``, ``pattern``, ``code``), so a player may draw it itself;
        with ``images=0`` no PNG is written (``"image": null``) and it must."""
        if self._shape is not None and tuple(self._shape) != plan.shape:
            raise DeviceError(
                f"display {self.name}: it has {self._shape[1]}x{self._shape[0]} pixels, the "
                f"plan's images {plan.n_cols}x{plan.n_rows}"
            )
        image = plan.images(int(index))
        self._request(image if self.images else None, plan.shape, plan.describe(index), timeout_s)
        return image

    def _request(
        self, image: torch.Tensor | None, shape: tuple[int, int], extra: dict, timeout_s
    ) -> None:
        self.seq += 1
        name = f"show_{self.seq:05d}.png"
        if image is not None:
            write_image(self.root / name, image, self.encoding)
        atomic_write_json(
            self.root / "request.json",
            {
                "seq": self.seq,
                "image": name if image is not None else None,
                "n_rows": int(shape[0]),
                "n_cols": int(shape[1]),
                **extra,
            },
        )
        t = self.timeout_s if timeout_s is None else float(timeout_s)
        wait_until(
            lambda: self._shown() == self.seq,
            t,
            f"display {self.name}: no player confirmed image {self.seq} ({name if image is not None else extra.get('pattern')})",
            f"the player must write {self.seq} into {self.root / 'shown'} once the image is on screen",
            poll_s=self.poll_s,
            sleep=self._sleep,
        )
        if not self.keep and self._prev is not None:
            self._prev.unlink(missing_ok=True)
        self._prev = self.root / name if image is not None else None


class NullDisplay(DisplayBase):
    """Shows nothing (for photos where the monitor does not matter)."""

    name = "none:"
    fallback_shape = (8, 8)  # named images (black, white...) are drawn this small: nothing is shown

    def show(self, image: torch.Tensor, timeout_s: float | None = None) -> None:
        check_shape(image, "H W 3", "monitor image")


def open_display(uri: DeviceURI, context: DeviceContext) -> FilesDisplay:
    uri.check_options(("rows", "cols", "timeout", "bits", "keep", "poll", "images"))
    if not uri.target:
        raise DeviceError(f"display {uri.text!r}: expected files:DIR (a folder the player watches)")
    rows, cols = uri.get("rows", None, int), uri.get("cols", None, int)
    if (rows is None) != (cols is None):
        raise DeviceError(f"display {uri.text!r}: give both rows and cols, or neither")
    return FilesDisplay(
        uri.target,
        shape=None if rows is None else (rows, cols),
        timeout_s=uri.get("timeout", context.timeout_s, float),
        bits=uri.get("bits", 8, int),
        keep=uri.get("keep", True, bool),
        poll_s=uri.get("poll", 0.02, float),
        images=uri.get("images", True, bool),
    )


def open_null_display(uri: DeviceURI, context: DeviceContext) -> NullDisplay:
    uri.check_options(())
    return NullDisplay()


__all__ = ["FilesDisplay", "NullDisplay", "open_display", "open_null_display"]
