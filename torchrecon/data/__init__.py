"""torchrecon.data: randomised virtual-lab datasets for learning (docs/learning.md).

- :class:`DatasetConfig`: the settings of a dataset (shape families, material, rig jitter,
  noise, image size, shard size, seed);
- :func:`make_sample`: sample ``i`` (a dict of arrays), depending only on the settings and
  ``(seed, i)``; :func:`sample_views` rebuilds its front/back correspondences;
- :func:`make_dataset`: a folder of npz shards, resumable, on an executor
  (:mod:`torchrecon.data.executors`: local processes or Ray);
- :class:`VirtualLabDataset` (shards) and :class:`OnTheFlyDataset` (traced in ``DataLoader``
  workers), equal sample for sample; :func:`collate_samples`, :class:`ViewPairCollate`.
"""

from torchrecon.data.config import FAMILIES, DatasetConfig
from torchrecon.data.datasets import (
    OnTheFlyDataset,
    ViewPairBatch,
    ViewPairCollate,
    VirtualLabDataset,
    collate_samples,
)
from torchrecon.data.executors import ExecutorError, LocalExecutor, RayExecutor, make_executor
from torchrecon.data.generate import FIELDS, make_sample, sample_rig, sample_shape, sample_views
from torchrecon.data.make import MakeReport, make_dataset

__all__ = [
    "DatasetConfig",
    "FAMILIES",
    "FIELDS",
    "make_sample",
    "sample_rig",
    "sample_shape",
    "sample_views",
    "make_dataset",
    "MakeReport",
    "VirtualLabDataset",
    "OnTheFlyDataset",
    "collate_samples",
    "ViewPairBatch",
    "ViewPairCollate",
    "ExecutorError",
    "LocalExecutor",
    "RayExecutor",
    "make_executor",
]
