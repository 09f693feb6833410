"""A trained prior: network, settings and version in one checkpoint; starting depths for PNC.

Checkpoint (``torch.save`` of plain types, read with ``weights_only=True``)::

    {"format": "torchrecon.prior", "version": 1, "torchrecon": "0.1.0",
     "architecture": {"name": "prior_unet", "in_channels": 14, "channels": [16, 32, 64],
                      "input_size": 32, "feature_version": 1},
     "settings": {... PriorTrainConfig ...}, "dataset": {...}, "metrics": {...},
     "state_dict": {...}}

A checkpoint of another format version, another architecture name or feature version, or
whose weights do not fit the architecture it names is refused in one line.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from torchrecon import __version__
from torchrecon.config import check_header
from torchrecon.errors import FormatError
from torchrecon.fileio import atomic_write_bytes
from torchrecon.prior.features import CHANNELS, FEATURE_VERSION, heights_to_depths, pair_features
from torchrecon.prior.net import PriorUNet
from torchrecon.surface import RayCorrespondences

FORMAT = "torchrecon.prior"
VERSION = 1
ARCH_NAME = "prior_unet"


class DepthPrior:
    """A :class:`PriorUNet` with its input size: maps a view pair to starting depths."""

    def __init__(self, net: PriorUNet, input_size: int = 32, meta: dict | None = None) -> None:
        self.net = net
        self.input_size = int(input_size)
        self.meta = meta or {}

    @classmethod
    def new(cls, channels: tuple[int, ...] = (16, 32, 64), input_size: int = 32) -> DepthPrior:
        return cls(PriorUNet(2 * len(CHANNELS), channels), input_size)

    def architecture(self) -> dict[str, Any]:
        return {
            "name": ARCH_NAME,
            "in_channels": self.net.in_channels,
            "channels": list(self.net.channels),
            "input_size": self.input_size,
            "feature_version": FEATURE_VERSION,
        }

    @torch.no_grad()
    def predict(self, views: list[RayCorrespondences]) -> torch.Tensor:
        """Starting depths ``(2, H, W)`` (camera z of each view's front surface, metres) of a
        front/back pair, in the views' dtype and device."""
        self.net.eval()
        f = pair_features(views, self.input_size)
        h = self.net(f["x"][None])[0].double()
        D = heights_to_depths(h, f, views)
        v0 = views[0].in_point
        return D.to(device=v0.device, dtype=v0.dtype)

    # ------------------------------------------------------------------ checkpoints
    def save(self, path: str | os.PathLike, **extra: Any) -> None:
        """Write the checkpoint atomically (``extra``: settings, dataset, metrics)."""
        import io

        doc = {
            "format": FORMAT,
            "version": VERSION,
            "torchrecon": __version__,
            "architecture": self.architecture(),
            **{k: v for k, v in extra.items()},
            "state_dict": {k: v.detach().cpu() for k, v in self.net.state_dict().items()},
        }
        buf = io.BytesIO()
        torch.save(doc, buf)
        atomic_write_bytes(path, buf.getvalue())

    @classmethod
    def load(cls, path: str | os.PathLike) -> DepthPrior:
        """Read a checkpoint written by :meth:`save`.

        Raises:
            FormatError: no such file, not a checkpoint, another format version, another
                architecture or feature version, or weights that do not fit it (one line).
        """
        path = Path(path)
        if not path.is_file():
            raise FormatError(f"prior checkpoint: expected a file at {path}, found none")
        try:
            doc = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # noqa: BLE001 (pickle, zip and torch errors alike)
            raise FormatError(
                f"{path}: expected a torchrecon prior checkpoint, found an unreadable file "
                f"({type(exc).__name__})"
            ) from None
        check_header(doc, FORMAT, VERSION, str(path), "prior checkpoint")
        arch = doc.get("architecture")
        if not isinstance(arch, dict) or arch.get("name") != ARCH_NAME:
            found = arch.get("name") if isinstance(arch, dict) else arch
            raise FormatError(f"{path}: expected architecture {ARCH_NAME!r}, found {found!r}")
        if arch.get("feature_version") != FEATURE_VERSION:
            raise FormatError(
                f"{path}: expected prior features version {FEATURE_VERSION}, found "
                f"{arch.get('feature_version')!r} (a checkpoint of another torchrecon version)"
            )
        try:
            net = PriorUNet(int(arch["in_channels"]), tuple(int(c) for c in arch["channels"]))
            net.load_state_dict(doc["state_dict"], strict=True)
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            msg = str(exc).strip().splitlines()[0] if str(exc) else type(exc).__name__
            raise FormatError(
                f"{path}: expected weights of the architecture it names "
                f"{ {k: arch.get(k) for k in ('in_channels', 'channels')} }, found others ({msg})"
            ) from None
        meta = {k: v for k, v in doc.items() if k != "state_dict"}
        return cls(net, int(arch.get("input_size", 32)), meta)


def prior_depths(checkpoint: str | os.PathLike, views: list[RayCorrespondences]) -> torch.Tensor:
    """Starting depths ``(2, H, W)`` of a view pair from the prior in ``checkpoint``."""
    return DepthPrior.load(checkpoint).predict(views)


__all__ = ["DepthPrior", "prior_depths", "FORMAT", "VERSION", "ARCH_NAME"]
