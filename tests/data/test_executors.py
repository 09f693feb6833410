"""Executors: local worker processes and Ray give the bytes of the inline run."""

from __future__ import annotations

import importlib.util
import socket

import pytest

from torchrecon.data import DatasetConfig, ExecutorError, LocalExecutor, make_dataset
from torchrecon.data.executors import make_executor
from torchrecon.data.shards import shard_name

CFG = DatasetConfig(size=12, shard_size=1)
HAS_RAY = importlib.util.find_spec("ray") is not None


def _shards(root, n):
    return [(root / shard_name(k)).read_bytes() for k in range(n)]


@pytest.mark.slow
def test_two_local_workers_give_the_inline_bytes(tmp_path):
    make_dataset(CFG, 3, tmp_path / "one")
    ex = LocalExecutor(2)
    try:
        rep = make_dataset(CFG, 3, tmp_path / "two", ex)
    finally:
        ex.close()
    assert rep.workers == 2 and rep.made == 3
    assert _shards(tmp_path / "one", 3) == _shards(tmp_path / "two", 3)


@pytest.mark.slow
def test_local_workers_start_once_and_serve_every_task(tmp_path):
    """warm_up starts every worker (one process each) and imports the task's modules there;
    the tasks after it, of any later call, run in those same processes (no start per task)."""
    import os

    from torchrecon.data.executors import _warm

    ex = LocalExecutor(2)
    try:
        ex.warm_up(("torchrecon.data.shards",))
        pids = {p for _, p in ex.imap_unordered(_warm, [(k, ((), 0.2)) for k in range(4)])}
        pids |= {p for _, p in ex.imap_unordered(_warm, [(k, ((), 0.2)) for k in range(4)])}
        assert len(pids) == 2 and os.getpid() not in pids
        rep = make_dataset(CFG, 2, tmp_path / "d", ex)
        assert rep.startup_s >= 0 and rep.made == 2
    finally:
        ex.close()
    inline = LocalExecutor(1)
    inline.warm_up(("torchrecon.data.shards",))  # imports here, starts nothing
    assert inline._pool is None


def _closed_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_ray_address_that_does_not_answer(tmp_path):
    if not HAS_RAY:
        with pytest.raises(ExecutorError, match=r"torchrecon\[ray\]"):
            make_executor("ray", 1, "127.0.0.1:1")
        return
    addr = f"127.0.0.1:{_closed_port()}"
    with pytest.raises(ExecutorError, match=f"ray address {addr}: expected a Ray cluster"):
        make_executor("ray", 1, addr, fallback="fail")
    warned = []
    ex = make_executor("ray", 2, addr, fallback="local", warn=warned.append)
    assert isinstance(ex, LocalExecutor) and ex.workers == 2
    assert len(warned) == 1 and "falling back to 2 local worker(s)" in warned[0]


@pytest.mark.slow
@pytest.mark.skipif(not HAS_RAY, reason="ray is not installed (the [ray] extra)")
def test_local_ray_with_two_cpus_gives_the_inline_bytes(tmp_path):
    make_dataset(CFG, 3, tmp_path / "one")
    ex = make_executor("ray", 2, "local")
    try:
        assert ex.name == "ray" and ex.workers == 2
        rep = make_dataset(CFG, 3, tmp_path / "ray", ex)
    finally:
        ex.close()
    assert rep.executor == "ray" and rep.made == 3
    assert _shards(tmp_path / "one", 3) == _shards(tmp_path / "ray", 3)
