"""Dataset folders: a manifest and npz shards, written atomically and resumably.

Layout of a dataset folder (format ``torchrecon.dataset`` v1, docs/learning.md)::

    DIR/dataset.json        manifest: format, version, config (DatasetConfig), fingerprint,
                            n, shard_size, the shard file names
    DIR/shard-00000.npz     samples [0, shard_size): every field of FIELDS stacked on axis 0,
    DIR/shard-00001.npz     plus "header" (JSON text as uint8: format torchrecon.dataset_shard,
    ...                     version, fingerprint, first, count)
    DIR/settings.json       the resolved settings of the run that made it

Why npz shards rather than WebDataset tars: a shard holds whole arrays per field (one
decompression per field, not one small file per sample), numpy reads them with no extra
dependency, random access by sample index is a shard lookup, and the package already writes
npz atomically. WebDataset's strength, streaming tar members from object storage, is not what
a CPU lab machine needs; a tar writer can be added beside this one if it is.

A shard is written in one atomic rename, so a kill leaves either the whole shard or none; a
resumed run skips every shard that reads back complete with the right fingerprint, and
rewrites any other (a truncated copy, a shard of another config).
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from pathlib import Path

import numpy as np

from torchrecon.config import check_header
from torchrecon.data.config import DatasetConfig
from torchrecon.data.generate import FIELDS, make_sample
from torchrecon.errors import FormatError
from torchrecon.fileio import atomic_write_bytes, atomic_write_json, read_json

MANIFEST = "dataset.json"
FORMAT = "torchrecon.dataset"
SHARD_FORMAT = "torchrecon.dataset_shard"
VERSION = 1


def shard_name(k: int) -> str:
    return f"shard-{k:05d}.npz"


def shard_ranges(n: int, shard_size: int) -> list[tuple[int, int]]:
    """``[(first, count), ...]`` of the shards of ``n`` samples."""
    return [(f, min(shard_size, n - f)) for f in range(0, n, shard_size)]


def manifest_doc(cfg: DatasetConfig, n: int) -> dict:
    return {
        "format": FORMAT,
        "version": VERSION,
        "n": n,
        "shard_size": cfg.shard_size,
        "fingerprint": cfg.fingerprint(),
        "fields": list(FIELDS),
        "shards": [shard_name(k) for k in range(len(shard_ranges(n, cfg.shard_size)))],
        "config": cfg.to_dict(),
    }


def read_manifest(root: str | os.PathLike) -> tuple[dict, DatasetConfig]:
    """The manifest of a dataset folder and its settings (header and settings checked)."""
    path = Path(root) / MANIFEST
    if not path.is_file():
        raise FormatError(f"{root}: expected a dataset folder with {MANIFEST}, found none")
    doc = read_json(path, "dataset manifest")
    check_header(doc, FORMAT, VERSION, str(path), "dataset")
    cfg = DatasetConfig.from_dict(doc.get("config"), f"{path} config")
    if doc.get("fingerprint") != cfg.fingerprint():
        raise FormatError(
            f"{path}: expected fingerprint {cfg.fingerprint()} of its config, found "
            f"{doc.get('fingerprint')!r} (edited by hand?)"
        )
    return doc, cfg


def encode_shard(samples: list[dict], fingerprint: str, first: int) -> bytes:
    """The npz bytes of a shard holding ``samples`` (indices ``first, first + 1, ...``)."""
    header = {
        "format": SHARD_FORMAT,
        "version": VERSION,
        "fingerprint": fingerprint,
        "first": first,
        "count": len(samples),
    }
    arrays = {k: np.stack([s[k] for s in samples]) for k in FIELDS}
    arrays["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def read_shard(
    path: str | os.PathLike, fingerprint: str, first: int, count: int
) -> dict[str, np.ndarray]:
    """Every field of a shard, checked: readable to the end, the header of this dataset (its
    fingerprint, first index and count), every field present with ``count`` samples.

    Raises:
        FormatError: one line naming the shard: truncated or not an npz, from another config,
            or holding other samples.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise FormatError(f"{path}: expected a dataset shard, found no file") from None
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as exc:
        raise FormatError(
            f"{path}: expected a complete dataset shard, found a truncated or unreadable file "
            f"({type(exc).__name__})"
        ) from None
    if "header" not in data:
        raise FormatError(f"{path}: expected a dataset shard with a header, found none")
    try:
        header = json.loads(bytes(data.pop("header")).decode())
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise FormatError(f"{path}: expected a JSON shard header, found unreadable bytes") from None
    check_header(header, SHARD_FORMAT, VERSION, str(path), "dataset shard")
    if header.get("fingerprint") != fingerprint:
        raise FormatError(
            f"{path}: expected a shard of dataset config {fingerprint}, found one of "
            f"{header.get('fingerprint')!r} (another config)"
        )
    if header.get("first") != first or header.get("count") != count:
        raise FormatError(
            f"{path}: expected samples {first}..{first + count - 1}, found "
            f"{header.get('first')!r} + {header.get('count')!r}"
        )
    for k in FIELDS:
        if k not in data or data[k].shape[:1] != (count,):
            found = "none" if k not in data else f"shape {data[k].shape}"
            raise FormatError(f"{path}: field '{k}': expected {count} samples, found {found}")
    return data


def shard_is_complete(path: Path, fingerprint: str, first: int, count: int) -> bool:
    try:
        read_shard(path, fingerprint, first, count)
    except FormatError:
        return False
    return True


def make_shard(cfg_dict: dict, first: int, count: int) -> tuple[int, bytes]:
    """Samples ``first .. first + count - 1`` of the dataset ``cfg_dict`` as shard bytes (the
    task an executor runs; ``cfg_dict`` keeps it picklable and small)."""
    import torch

    torch.set_num_threads(1)
    cfg = DatasetConfig.from_dict(cfg_dict, "dataset config")
    samples = [make_sample(cfg, i) for i in range(first, first + count)]
    return first, encode_shard(samples, cfg.fingerprint(), first)


def prepare_folder(root: Path, cfg: DatasetConfig, n: int, overwrite: bool) -> list[int]:
    """Write (or check) the manifest of ``root`` and return the shard numbers still to make.

    Raises:
        FormatError: ``root`` holds a dataset of other settings or another ``n`` (and not
            ``overwrite``).
    """
    doc = manifest_doc(cfg, n)
    path = root / MANIFEST
    if path.exists() and not overwrite:
        old = read_json(path, "dataset manifest")
        check_header(old, FORMAT, VERSION, str(path), "dataset")
        for key in ("fingerprint", "n", "shard_size"):
            if old.get(key) != doc[key]:
                raise FormatError(
                    f"{path}: expected a dataset of these settings to resume ({key} "
                    f"{doc[key]!r}), found {old.get(key)!r} (another config; use --overwrite "
                    f"or another --out)"
                )
    root.mkdir(parents=True, exist_ok=True)
    if overwrite:
        for old_shard in root.glob("shard-*.npz"):
            old_shard.unlink()
    atomic_write_json(path, doc)
    ranges = shard_ranges(n, cfg.shard_size)
    fp = cfg.fingerprint()
    return [
        k
        for k, (f, c) in enumerate(ranges)
        if not shard_is_complete(root / shard_name(k), fp, f, c)
    ]


def write_shard(root: Path, k: int, data: bytes) -> None:
    atomic_write_bytes(root / shard_name(k), data)


__all__ = [
    "MANIFEST",
    "encode_shard",
    "make_shard",
    "manifest_doc",
    "prepare_folder",
    "read_manifest",
    "read_shard",
    "shard_name",
    "shard_ranges",
    "write_shard",
]
