"""Map-style datasets over the virtual lab: from shards, or rendered on the fly.

Both give sample ``i`` as a ``dict`` of tensors (the fields of
:data:`torchrecon.data.generate.FIELDS`, unbatched), the same in every process: a
:class:`VirtualLabDataset` reads what :func:`~torchrecon.data.make.make_dataset` wrote, an
:class:`OnTheFlyDataset` traces it in the ``DataLoader`` worker that asks for it. Collate
functions batch them (:func:`collate_samples`) or turn them into the surface stage's typed
data (:class:`ViewPairCollate`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from torchrecon.data.config import DatasetConfig
from torchrecon.data.executors import _one_thread
from torchrecon.data.generate import FIELDS, make_sample, sample_views
from torchrecon.data.shards import read_manifest, read_shard, shard_ranges
from torchrecon.errors import FormatError
from torchrecon.surface import RayCorrespondences

Sample = dict[str, torch.Tensor]


def _tensors(sample: dict[str, np.ndarray]) -> Sample:
    return {k: torch.from_numpy(np.array(sample[k])) for k in FIELDS}


class VirtualLabDataset(torch.utils.data.Dataset):
    """The samples of a dataset folder (``torchrecon dataset make``), by index.

    One shard is held in memory at a time per process (the last one read), so a sequential or
    shard-ordered pass reads each shard once.

    Raises:
        FormatError: not a dataset folder, a shard missing (at construction), a shard truncated
            or of another config (when it is first read); one line naming the file.
    """

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        self.manifest, self.config = read_manifest(self.root)
        self.n = int(self.manifest["n"])
        self._ranges = shard_ranges(self.n, int(self.manifest["shard_size"]))
        self._names = list(self.manifest["shards"])
        if len(self._names) != len(self._ranges):
            raise FormatError(
                f"{self.root}: expected {len(self._ranges)} shards in the manifest, found "
                f"{len(self._names)}"
            )
        missing = [s for s in self._names if not (self.root / s).is_file()]
        if missing:
            raise FormatError(
                f"{self.root / missing[0]}: expected a dataset shard, found none ({len(missing)} "
                f"of {len(self._names)} missing: resume with 'torchrecon dataset make')"
            )
        self._fp = self.config.fingerprint()
        self._cache: tuple[int, dict[str, np.ndarray]] | None = None

    def __len__(self) -> int:
        return self.n

    def check(self) -> int:
        """Read every shard back (:class:`FormatError` on the first one truncated or of another
        config); returns the number of shards."""
        for k in range(len(self._ranges)):
            self._shard(k)
        return len(self._ranges)

    def _shard(self, k: int) -> dict[str, np.ndarray]:
        if self._cache is None or self._cache[0] != k:
            first, count = self._ranges[k]
            self._cache = (k, read_shard(self.root / self._names[k], self._fp, first, count))
        return self._cache[1]

    def __getitem__(self, i: int) -> Sample:
        if not -self.n <= i < self.n:
            raise IndexError(f"sample {i}: expected an index in [0, {self.n}), found {i}")
        i = i % self.n
        k = i // int(self.manifest["shard_size"])
        data = self._shard(k)
        j = i - self._ranges[k][0]
        return _tensors({f: data[f][j] for f in FIELDS})


class OnTheFlyDataset(torch.utils.data.Dataset):
    """Samples ``0 .. n - 1`` of ``config`` traced when asked for (in the ``DataLoader``
    worker), equal to the shards :func:`~torchrecon.data.make.make_dataset` writes."""

    def __init__(self, config: DatasetConfig, n: int) -> None:
        if n < 0:
            raise FormatError(f"n: expected a count >= 0, found {n}")
        self.config = config
        self.n = n

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> Sample:
        if not -self.n <= i < self.n:
            raise IndexError(f"sample {i}: expected an index in [0, {self.n}), found {i}")
        return _tensors(_one_thread(make_sample, self.config, i % self.n))


def collate_samples(batch: list[Sample]) -> Sample:
    """Stack samples into a batch: every field gets a leading dimension ``B``
    (``screen_points (B, 2, 2, H, W, 2)``, ``depth (B, 2, H, W)``, ``ior (B,)``, ...)."""
    if not batch:
        raise FormatError("collate: expected at least one sample, found none")
    return {k: torch.stack([s[k] for s in batch]) for k in batch[0]}


@dataclass
class ViewPairBatch:
    """A batch as the surface stage takes it: ``pairs[b] = [front, back]``
    (:class:`~torchrecon.surface.RayCorrespondences`, ``(H, W)`` each) with the ground truth
    ``depth (B, 2, H, W)``, ``normal (B, 2, H, W, 3)``, ``valid (B, 2, H, W)``, ``ior (B,)``
    and the sample indices ``index (B,)``."""

    pairs: list[list[RayCorrespondences]]
    depth: torch.Tensor
    normal: torch.Tensor
    valid: torch.Tensor
    ior: torch.Tensor
    index: torch.Tensor


class ViewPairCollate:
    """``collate_fn`` turning samples of ``config`` into a :class:`ViewPairBatch` (picklable,
    for ``DataLoader`` workers)."""

    def __init__(self, config: DatasetConfig, dtype: torch.dtype = torch.float32) -> None:
        self.config = config
        self.dtype = dtype

    def __call__(self, batch: list[Sample]) -> ViewPairBatch:
        b = collate_samples(batch)
        return ViewPairBatch(
            pairs=[sample_views(s, self.config, self.dtype) for s in batch],
            depth=b["depth"].to(self.dtype), normal=b["normal"].to(self.dtype),
            valid=b["valid"], ior=b["ior"].to(self.dtype), index=b["index"],
        )  # fmt: skip


__all__ = [
    "VirtualLabDataset",
    "OnTheFlyDataset",
    "collate_samples",
    "ViewPairBatch",
    "ViewPairCollate",
]
