"""Datasets of the virtual lab: determinism, ground truth, shards, resuming, bad shards."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest
import torch

from torchrecon.data import (
    DatasetConfig,
    OnTheFlyDataset,
    ViewPairCollate,
    VirtualLabDataset,
    collate_samples,
    make_dataset,
    make_sample,
    sample_rig,
    sample_shape,
    sample_views,
)
from torchrecon.data.shards import shard_name
from torchrecon.errors import FormatError
from torchrecon.surface.synthetic import trace_view

SMALL = {"size": 16, "shard_size": 2, "families": ["waves", "superquadric", "harmonic"]}


def _cfg(**kw) -> DatasetConfig:
    return DatasetConfig.from_dict({**SMALL, **kw})


def _equal(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(
        np.array_equal(np.asarray(a[k]), np.asarray(b[k])) for k in a
    )


class TestSamples:
    def test_sample_depends_only_on_seed_and_index(self):
        cfg = _cfg()
        a = make_sample(cfg, 3)
        assert _equal(a, make_sample(cfg, 3))
        assert _equal(a, make_sample(cfg.replace(shard_size=7), 3))  # layout only
        assert not np.array_equal(a["screen_points"], make_sample(cfg, 4)["screen_points"])
        b = make_sample(cfg.replace(seed=1), 3)
        assert float(a["ior"]) != float(b["ior"])
        assert cfg.fingerprint() == cfg.replace(shard_size=7).fingerprint()
        assert cfg.fingerprint() != cfg.replace(seed=1).fingerprint()

    def test_ranges_are_respected(self):
        cfg = _cfg(ior=[1.45, 1.55], noise_px=[0.2, 0.3], absorption=[5.0, 6.0])
        for i in range(4):
            s = make_sample(cfg, i)
            assert 1.45 <= float(s["ior"]) <= 1.55
            assert 0.2 <= float(s["noise_px"]) <= 0.3
            assert 0.55 <= s["rig"][0] <= 0.65 and abs(s["rig"][1]) <= math.radians(5) + 1e-12
            assert s["valid"].any() and not (s["valid"] & ~s["object_mask"]).any()
            # transmittance: exp(-absorption * path) in (0, 1] on the object, 1 off it
            t = s["transmittance"]
            assert (t[~s["valid"]] == 1).all() and (t[s["valid"]] < 1).all() and (t > 0).all()

    def test_sphere_ground_truth_is_the_closed_form(self):
        # a superquadric with exponents 1 and equal axes is a sphere of the base radius
        r = 0.04
        cfg = _cfg(
            size=24, families=["superquadric"], sq_exponent=[1.0, 1.0], sq_aspect=[1.0, 1.0],
            radius=[r, r], center_jitter=0.0, noise_px=[0.0, 0.0],
        )  # fmt: skip
        s = make_sample(cfg, 0)
        assert sample_shape(cfg, 0).diameter == pytest.approx(2 * r, rel=1e-3)
        rig = sample_rig(cfg, s["rig"])
        for v, angle in enumerate((0.0, math.pi)):
            cam, _ = rig.in_object_frame(angle)
            o, d = cam.pixel_rays()
            o, d = o.reshape(-1, 3).reshape(24, 24, 3), d.reshape(24, 24, 3)
            b = (o * d).sum(-1)
            disc = b * b - ((o * o).sum(-1) - r * r)
            hit = disc > 0
            t = -b - torch.sqrt(disc.clamp_min(0))
            z = cam.world_to_camera((o + t[..., None] * d).reshape(1, -1, 3))[0, :, 2]
            z = z.reshape(hit.shape)
            m = torch.as_tensor(s["object_mask"][v])
            assert torch.equal(m[2:-2, 2:-2], hit[2:-2, 2:-2])  # rim pixels may graze
            both = m & hit
            err = (torch.as_tensor(s["depth"][v]).double() - z)[both].abs().max()
            assert float(err) < 2e-6  # float32 storage of ~0.6 m
            n = torch.as_tensor(s["normal"][v]).double()[both]
            p = (o + t[..., None] * d)[both] / r
            assert float((n - p).norm(dim=-1).max()) < 1e-5

    def test_views_rebuild_the_incident_rays(self):
        cfg = _cfg(size=20, noise_px=[0.0, 0.0])
        s = make_sample(cfg, 1)
        views = sample_views(s, cfg, torch.float64)
        shape, rig = sample_shape(cfg, 1), sample_rig(cfg, s["rig"])
        for v, angle in enumerate((0.0, math.pi)):
            tv = trace_view(shape, rig, float(s["ior"]), angle, n_march=cfg.n_march)
            c = views[v]
            assert torch.equal(c.valid, tv.valid) and c.n_valid > 10
            # the incident ray passes through the traced back point (float32 screen points)
            w = tv.back_point[c.valid] - c.in_point[c.valid]
            d = c.in_dir[c.valid]
            miss = (w - (w * d).sum(-1, keepdim=True) * d).norm(dim=-1)
            assert float(miss.max()) < 1e-5

    def test_bad_settings_are_one_line(self):
        with pytest.raises(FormatError, match="field 'ior': expected lo <= hi"):
            _cfg(ior=[1.6, 1.5])
        with pytest.raises(FormatError, match="field 'families'"):
            _cfg(families=["teapot"])
        with pytest.raises(FormatError, match="unknown field 'sizee'"):
            DatasetConfig.from_dict({"sizee": 3})


class TestShards:
    def test_shards_equal_on_the_fly_and_dataloader(self, tmp_path):
        cfg = _cfg()
        rep = make_dataset(cfg, 5, tmp_path / "ds")
        assert (rep.shards, rep.made, rep.skipped, rep.samples_made) == (3, 3, 0, 5)
        ds = VirtualLabDataset(tmp_path / "ds")
        fly = OnTheFlyDataset(cfg, 5)
        assert len(ds) == len(fly) == 5
        for i in (0, 3, 4, -1):
            assert _equal(ds[i], fly[i])
        with pytest.raises(IndexError):
            ds[5]
        # the on-the-fly samples traced in two DataLoader worker processes are the same
        loader = torch.utils.data.DataLoader(
            fly, batch_size=2, num_workers=2, collate_fn=collate_samples
        )
        got = [b for b in loader]
        want = collate_samples([ds[i] for i in range(5)])
        for k, v in want.items():
            assert torch.equal(torch.cat([b[k] for b in got]), v), k

    def test_collate_to_view_pairs(self, tmp_path):
        cfg = _cfg()
        fly = OnTheFlyDataset(cfg, 3)
        batch = ViewPairCollate(cfg)([fly[0], fly[2]])
        assert batch.depth.shape == (2, 2, 16, 16) and batch.normal.shape == (2, 2, 16, 16, 3)
        assert batch.index.tolist() == [0, 2] and batch.ior.dtype == torch.float32
        assert len(batch.pairs) == 2 and all(len(p) == 2 for p in batch.pairs)
        assert torch.equal(batch.pairs[1][1].valid, batch.valid[1, 1])

    def test_resume_skips_complete_shards_and_redoes_bad_ones(self, tmp_path):
        cfg = _cfg()
        root = tmp_path / "ds"
        make_dataset(cfg, 5, root)
        before = {k: (root / shard_name(k)).read_bytes() for k in range(3)}
        data = (root / shard_name(2)).read_bytes()
        (root / shard_name(2)).write_bytes(data[: len(data) // 2])  # a truncated copy
        with pytest.raises(FormatError, match="shard-00002.npz: .*truncated"):
            VirtualLabDataset(root).check()
        (root / shard_name(1)).unlink()  # killed before this shard was written
        rep = make_dataset(cfg, 5, root)
        assert (rep.made, rep.skipped, rep.samples_made) == (2, 1, 3)
        for k in range(3):
            assert (root / shard_name(k)).read_bytes() == before[k]
        assert make_dataset(cfg, 5, root).made == 0

    def test_other_config_is_refused(self, tmp_path):
        cfg = _cfg()
        make_dataset(cfg, 4, tmp_path / "a")
        with pytest.raises(FormatError, match="another config"):
            make_dataset(cfg.replace(seed=3), 4, tmp_path / "a")
        with pytest.raises(FormatError, match="n"):
            make_dataset(cfg, 6, tmp_path / "a")
        # a shard copied in from a dataset of another seed
        make_dataset(cfg.replace(seed=3), 4, tmp_path / "b")
        shutil.copy(tmp_path / "b" / shard_name(1), tmp_path / "a" / shard_name(1))
        ds = VirtualLabDataset(tmp_path / "a")
        assert _equal(ds[0], make_sample(cfg, 0))
        with pytest.raises(FormatError, match=r"shard-00001.npz: .*another config"):
            ds[2]
        # overwrite replaces it
        rep = make_dataset(cfg.replace(seed=3), 4, tmp_path / "a", overwrite=True)
        assert rep.made == 2

    def test_missing_shard_and_not_a_dataset(self, tmp_path):
        with pytest.raises(FormatError, match="expected a dataset folder"):
            VirtualLabDataset(tmp_path)
        cfg = _cfg()
        make_dataset(cfg, 3, tmp_path / "ds")
        (tmp_path / "ds" / shard_name(0)).unlink()
        with pytest.raises(FormatError, match="resume with"):
            VirtualLabDataset(tmp_path / "ds")
