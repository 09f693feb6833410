"""A trained prior: network, settings and version in one checkpoint; where PNC starts.

Checkpoint (``torch.save`` of plain types, read with ``weights_only=True``)::

    {"format": "torchrecon.prior", "version": 2, "torchrecon": "0.1.0",
     "architecture": {"name": "prior_unet", "in_channels": 14, "channels": [16, 32, 64],
                      "input_size": 32, "feature_version": 1,
                      "ior_head": true, "ior_range": [1.4, 1.7]},
     "settings": {... PriorTrainConfig ...}, "dataset": {...}, "metrics": {...},
     "state_dict": {...}}

Version 2 adds the IOR head (``ior_head``; ``ior_range``: the training set's IOR range, which
bounds the prediction). A version 1 checkpoint (depth-only, written before the head existed)
is read as a depth-only prior: :meth:`DepthPrior.predict_start` then gives no IOR and PNC
searches the IOR as from any other start. A checkpoint of another format version, another
architecture name or feature version, or whose weights do not fit the architecture it names is
refused in one line.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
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
VERSION = 2
READS = (1, 2)
ARCH_NAME = "prior_unet"


@dataclass
class PriorStart:
    """What a prior proposes for a view pair: ``depths (2, H, W)`` (camera z of each view's
    front surface, metres, in the views' dtype and device) and ``ior`` (a float, or None for a
    depth-only prior)."""

    depths: torch.Tensor
    ior: float | None


class DepthPrior:
    """A :class:`PriorUNet` with its input size (and, with an IOR head, the IOR range that
    bounds its IOR): maps a view pair to starting depths and IOR."""

    def __init__(
        self,
        net: PriorUNet,
        input_size: int = 32,
        meta: dict | None = None,
        ior_range: tuple[float, float] | None = None,
    ) -> None:
        self.net = net
        self.input_size = int(input_size)
        self.meta = meta or {}
        if (net.ior_head is None) != (ior_range is None):
            raise FormatError(
                "prior: expected an IOR range with an IOR head and none without, found "
                f"ior_range {ior_range} and {'an' if net.ior_head is not None else 'no'} IOR head"
            )
        self.ior_range = None if ior_range is None else (float(ior_range[0]), float(ior_range[1]))

    @classmethod
    def new(
        cls,
        channels: tuple[int, ...] = (16, 32, 64),
        input_size: int = 32,
        ior_range: tuple[float, float] | None = None,
    ) -> DepthPrior:
        """An untrained prior (the inflate start; with ``ior_range``, the IOR head says the
        middle of the range)."""
        net = PriorUNet(2 * len(CHANNELS), channels, ior_head=ior_range is not None)
        return cls(net, input_size, ior_range=ior_range)

    @property
    def has_ior(self) -> bool:
        return self.ior_range is not None

    def architecture(self) -> dict[str, Any]:
        return {
            "name": ARCH_NAME,
            "in_channels": self.net.in_channels,
            "channels": list(self.net.channels),
            "input_size": self.input_size,
            "feature_version": FEATURE_VERSION,
            "ior_head": self.has_ior,
            "ior_range": None if self.ior_range is None else list(self.ior_range),
        }

    def ior_of(self, t: torch.Tensor) -> torch.Tensor:
        """The IOR of the head's output ``t`` (any shape, in (0, 1)): ``lo + (hi - lo) t``."""
        lo, hi = self.ior_range
        return lo + (hi - lo) * t

    @torch.no_grad()
    def predict(self, views: list[RayCorrespondences]) -> torch.Tensor:
        """Starting depths ``(2, H, W)`` (camera z of each view's front surface, metres) of a
        front/back pair, in the views' dtype and device."""
        return self.predict_start(views).depths

    @torch.no_grad()
    def predict_start(self, views: list[RayCorrespondences]) -> PriorStart:
        """Starting depths ``(2, H, W)`` and IOR (None for a depth-only prior) of a front/back
        pair."""
        self.net.eval()
        f = pair_features(views, self.input_size)
        if self.has_ior:
            h, t = self.net.forward_with_ior(f["x"][None])
            ior = float(self.ior_of(t[0].double()))
        else:
            h, ior = self.net(f["x"][None]), None
        D = heights_to_depths(h[0].double(), f, views)
        v0 = views[0].in_point
        return PriorStart(D.to(device=v0.device, dtype=v0.dtype), ior)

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
        version = check_header(doc, FORMAT, READS, str(path), "prior checkpoint")
        arch = doc.get("architecture")
        if not isinstance(arch, dict) or arch.get("name") != ARCH_NAME:
            found = arch.get("name") if isinstance(arch, dict) else arch
            raise FormatError(f"{path}: expected architecture {ARCH_NAME!r}, found {found!r}")
        if arch.get("feature_version") != FEATURE_VERSION:
            raise FormatError(
                f"{path}: expected prior features version {FEATURE_VERSION}, found "
                f"{arch.get('feature_version')!r} (a checkpoint of another torchrecon version)"
            )
        ior_range = arch.get("ior_range") if version >= 2 and arch.get("ior_head") else None
        if ior_range is not None:
            ok = isinstance(ior_range, list | tuple) and len(ior_range) == 2
            ok = ok and all(isinstance(x, int | float) and math.isfinite(x) for x in ior_range)
            if not ok or not 1.0 < ior_range[0] < ior_range[1]:
                raise FormatError(
                    f"{path}: expected an IOR range [low, high] with 1 < low < high, found "
                    f"{ior_range!r}"
                )
        try:
            net = PriorUNet(
                int(arch["in_channels"]),
                tuple(int(c) for c in arch["channels"]),
                ior_head=ior_range is not None,
            )
            net.load_state_dict(doc["state_dict"], strict=True)
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            msg = str(exc).strip().splitlines()[0] if str(exc) else type(exc).__name__
            raise FormatError(
                f"{path}: expected weights of the architecture it names "
                f"{ {k: arch.get(k) for k in ('in_channels', 'channels')} }, found others ({msg})"
            ) from None
        meta = {k: v for k, v in doc.items() if k != "state_dict"}
        return cls(net, int(arch.get("input_size", 32)), meta, ior_range)


def prior_depths(checkpoint: str | os.PathLike, views: list[RayCorrespondences]) -> torch.Tensor:
    """Starting depths ``(2, H, W)`` of a view pair from the prior in ``checkpoint``."""
    return DepthPrior.load(checkpoint).predict(views)


__all__ = ["DepthPrior", "PriorStart", "prior_depths", "FORMAT", "VERSION", "READS", "ARCH_NAME"]
