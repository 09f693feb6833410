"""The prior's network: a small U-Net in plain torch (no downloaded weights)."""

from __future__ import annotations

import torch
from torch import nn

from torchrecon.errors import ShapeError


def _block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1),
        nn.GroupNorm(min(8, cout), cout),
        nn.SiLU(),
        nn.Conv2d(cout, cout, 3, padding=1),
        nn.GroupNorm(min(8, cout), cout),
        nn.SiLU(),
    )


class PriorUNet(nn.Module):
    """``(B, in_channels, S, S)`` -> ``(B, 2, S, S)`` residual heights over the inflated
    silhouettes (channel ``inflate_channels``), for both views.

    ``channels``: the widths of the levels (e.g. ``(16, 32, 64)``: ``S`` must be divisible by
    ``2^(len - 1)``). The output layer starts at zero, so an untrained prior is the inflate
    start.

    ``ior_head``: also a scalar per sample (:meth:`forward_with_ior`): a branch of its own (two
    convolution blocks of the first two widths on the input, their features averaged and
    max-pooled over the map, a two-layer MLP and a sigmoid): ``t (B,)`` in (0, 1), the IOR's
    place in the training set's range (its last layer starts at zero: an untrained head says
    the middle of the range). Its own branch, because an IOR loss through the U-Net's encoder
    cost the depths a quarter of their accuracy (docs/learning.md).
    """

    def __init__(
        self,
        in_channels: int = 14,
        channels: tuple[int, ...] = (16, 32, 64),
        inflate_channels: tuple[int, int] = (2, 9),
        ior_head: bool = False,
    ) -> None:
        super().__init__()
        self.in_channels = in_channels
        self.channels = tuple(channels)
        self.inflate_channels = tuple(inflate_channels)
        self.down = nn.ModuleList()
        c = in_channels
        for w in self.channels:
            self.down.append(_block(c, w))
            c = w
        self.up = nn.ModuleList()
        self.upconv = nn.ModuleList()
        for w in reversed(self.channels[:-1]):
            self.upconv.append(nn.ConvTranspose2d(c, w, 2, stride=2))
            self.up.append(_block(2 * w, w))
            c = w
        self.head = nn.Conv2d(c, 2, 1)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)
        self.ior_head = None
        if ior_head:
            w = list(self.channels[:2]) if len(self.channels) > 1 else [self.channels[0]] * 2
            self.ior_branch = nn.ModuleList([_block(in_channels, w[0]), _block(w[0], w[1])])
            self.ior_head = nn.Sequential(
                nn.Linear(2 * sum(w), self.channels[-1]), nn.SiLU(), nn.Linear(self.channels[-1], 1)
            )
            nn.init.zeros_(self.ior_head[2].weight)
            nn.init.zeros_(self.ior_head[2].bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Heights ``(B, 2, S, S)`` of input ``x (B, in_channels, S, S)``."""
        return self._run(x, False)[0]

    def forward_with_ior(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Heights ``(B, 2, S, S)`` and the IOR's place ``t (B,)`` in (0, 1) (needs ``ior_head``)."""
        if self.ior_head is None:
            raise ShapeError("prior network: expected an IOR head, found a depth-only network")
        h, t = self._run(x, True)
        return h, t

    def _run(self, x: torch.Tensor, with_ior: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
        n = 2 ** (len(self.channels) - 1)
        if x.ndim != 4 or x.shape[1] != self.in_channels or x.shape[-1] % n or x.shape[-2] % n:
            raise ShapeError(
                f"prior input: expected (B, {self.in_channels}, S, S) with S divisible by {n}, "
                f"found {tuple(x.shape)}"
            )
        skips = []
        h = x
        for i, blk in enumerate(self.down):
            h = blk(h)
            if i < len(self.down) - 1:
                skips.append(h)
                h = nn.functional.max_pool2d(h, 2)
        for upc, blk in zip(self.upconv, self.up, strict=True):
            h = upc(h)
            h = blk(torch.cat([h, skips.pop()], 1))
        t = None
        if with_ior:
            g, pooled = x, []
            for i, blk in enumerate(self.ior_branch):
                g = blk(g if i == 0 else nn.functional.max_pool2d(g, 2))
                pooled += [g.mean((-2, -1)), g.amax((-2, -1))]
            t = torch.sigmoid(self.ior_head(torch.cat(pooled, 1)))[:, 0]
        base = x[:, list(self.inflate_channels)]
        return base + self.head(h), t


__all__ = ["PriorUNet"]
