"""Generate a dataset folder: the shards still missing, on an executor, resumably."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from torchrecon.data.config import DatasetConfig
from torchrecon.data.executors import LocalExecutor, RayExecutor
from torchrecon.data.shards import make_shard, prepare_folder, shard_ranges, write_shard


@dataclass
class MakeReport:
    """What a :func:`make_dataset` run did: shards made and skipped (complete already), the
    samples made, the wall time and the throughput (samples per second, and per worker), and
    the seconds the executor took to start its workers before that (``startup_s``, not in
    ``seconds``)."""

    n: int
    shards: int
    made: int
    skipped: int
    samples_made: int
    seconds: float
    workers: int
    executor: str
    startup_s: float = 0.0

    @property
    def samples_per_s(self) -> float:
        return self.samples_made / self.seconds if self.seconds > 0 else float("nan")

    @property
    def samples_per_s_per_worker(self) -> float:
        return self.samples_per_s / max(self.workers, 1)

    def to_dict(self) -> dict:
        return {
            **self.__dict__,
            "samples_per_s": self.samples_per_s,
            "samples_per_s_per_worker": self.samples_per_s_per_worker,
        }


def make_dataset(
    cfg: DatasetConfig,
    n: int,
    out: str | os.PathLike,
    executor: LocalExecutor | RayExecutor | None = None,
    overwrite: bool = False,
    progress: Callable[[int], None] | None = None,
) -> MakeReport:
    """Write samples ``0 .. n - 1`` of ``cfg`` into the folder ``out`` (see
    :mod:`torchrecon.data.shards`): the manifest first, then every shard not already complete,
    each in one atomic write as its task finishes.

    Args:
        cfg: the dataset settings.
        n: number of samples.
        out: the dataset folder; a folder holding a dataset of the same settings and ``n`` is
            resumed, one of other settings refused (unless ``overwrite``).
        executor: where the shards are made (default: this process).
        progress: called with the number of samples of every shard written.
    """
    root = Path(out)
    todo = prepare_folder(root, cfg, n, overwrite)
    ranges = shard_ranges(n, cfg.shard_size)
    ex = executor or LocalExecutor(1)
    cfg_dict = cfg.to_dict()
    t_start = time.perf_counter()
    if todo:  # every worker started and importing the tracer before the clock
        ex.warm_up(("torchrecon.data.shards",))
    t0 = time.perf_counter()
    made = 0
    for k, (first, data) in ex.imap_unordered(
        make_shard, ((k, (cfg_dict, *ranges[k])) for k in todo)
    ):
        assert first == ranges[k][0]
        write_shard(root, k, data)
        made += ranges[k][1]
        if progress is not None:
            progress(ranges[k][1])
    return MakeReport(
        n=n, shards=len(ranges), made=len(todo), skipped=len(ranges) - len(todo),
        samples_made=made, seconds=time.perf_counter() - t0, workers=ex.workers,
        executor=ex.name, startup_s=t0 - t_start,
    )  # fmt: skip


__all__ = ["MakeReport", "make_dataset"]
