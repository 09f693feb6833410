"""The hybrid prior: features, network, checkpoints (and their refusals), training, CLI."""

from __future__ import annotations

import json

import pytest
import torch

from torchrecon.cli import main
from torchrecon.data import DatasetConfig, OnTheFlyDataset, make_dataset, sample_views
from torchrecon.errors import FormatError, ShapeError
from torchrecon.prior import (
    CHANNELS,
    DepthPrior,
    PriorTrainConfig,
    PriorUNet,
    pair_features,
    train_prior,
)
from torchrecon.prior.features import depths_to_heights, heights_to_depths
from torchrecon.surface import initial_depths

CFG = DatasetConfig(size=32, shard_size=4, noise_px=(0.0, 0.3))


@pytest.fixture(scope="module")
def views():
    return sample_views(OnTheFlyDataset(CFG, 2)[1], CFG, torch.float64)


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("prior") / "ds"
    make_dataset(CFG, 8, root)
    return root


class TestFeatures:
    def test_shapes_and_scales(self, views):
        f = pair_features(views, 16)
        assert f["x"].shape == (2 * len(CHANNELS), 16, 16) and f["x"].dtype == torch.float32
        assert torch.isfinite(f["x"]).all()
        # the silhouette channel of each view is a crop of its silhouette: inside, mostly 1
        assert f["x"][0].max() == pytest.approx(1.0) and f["x"][7].max() == pytest.approx(1.0)
        # z_c is the depth of the turntable axis: about the camera distance
        rig_d = float(OnTheFlyDataset(CFG, 2)[1]["rig"][0])
        assert torch.allclose(f["zc"], torch.full((2,), rig_d, dtype=torch.float64), atol=0.01)

    def test_heights_and_depths_are_inverse(self, views):
        f = pair_features(views, 16)
        D = torch.stack([v.object_mask.double() for v in views]) * 0.01 + 0.6
        h = depths_to_heights(D, f)
        assert torch.allclose(f["zc"][:, None, None] - f["R"][:, None, None] * h, D)
        # a constant height map maps back to z_c - R h on the silhouettes and z_c outside
        back = heights_to_depths(torch.full((2, 16, 16), 0.5, dtype=torch.float64), f, views)
        for k, v in enumerate(views):
            m = v.object_mask
            assert torch.allclose(back[k][m], f["zc"][k] - 0.5 * f["R"][k])
            assert torch.allclose(back[k][~m], f["zc"][k].expand(int((~m).sum())))

    def test_untrained_prior_is_the_inflate_start(self, views):
        # the output layer starts at zero: the prior is the inflated silhouette, resampled
        D = DepthPrior.new((8, 16), 32).predict(views)
        D_infl, _ = initial_depths(views, "inflate")
        for k, v in enumerate(views):
            m = v.object_mask
            assert torch.allclose(D[k][~m], D_infl[k][~m], atol=1e-9)
            R = float(pair_features(views, 32)["R"][k])
            assert float((D[k] - D_infl[k])[m].abs().mean()) < 0.1 * R

    def test_empty_silhouette_is_refused(self, views):
        empty = views[1].replace(object_mask=torch.zeros_like(views[1].object_mask),
                                 valid=torch.zeros_like(views[1].valid))  # fmt: skip
        with pytest.raises(ShapeError, match="view 1: expected a silhouette"):
            pair_features([views[0], empty])


def test_network_shapes_and_errors():
    net = PriorUNet(14, (8, 16, 32))
    x = torch.randn(3, 14, 16, 16)
    assert torch.equal(net(x), x[:, [2, 9]])  # zero head: the inflate channels
    with pytest.raises(ShapeError, match="divisible by 4"):
        net(torch.randn(1, 14, 10, 10))


class TestCheckpoints:
    def test_round_trip_and_refusals(self, views, tmp_path):
        p = DepthPrior.new((8, 16), 16)
        torch.manual_seed(0)
        for q in p.net.parameters():
            q.data.normal_(0, 0.05)
        path = tmp_path / "p.ckpt"
        p.save(path, settings={"epochs": 1})
        q = DepthPrior.load(path)
        assert q.input_size == 16 and q.meta["settings"] == {"epochs": 1}
        assert torch.equal(p.predict(views), q.predict(views))
        doc = torch.load(path, weights_only=True)

        def refused(change, match):
            bad = {**doc, **change}
            torch.save(bad, tmp_path / "bad.ckpt")
            with pytest.raises(FormatError, match=match) as exc:
                DepthPrior.load(tmp_path / "bad.ckpt")
            assert "\n" not in str(exc.value)

        refused({"version": 2}, "expected prior checkpoint version 1, found 2")
        refused({"format": "x"}, "expected format 'torchrecon.prior'")
        refused({"architecture": {**doc["architecture"], "name": "resnet"}}, "architecture")
        refused({"architecture": {**doc["architecture"], "feature_version": 0}}, "another")
        refused({"architecture": {**doc["architecture"], "channels": [8, 32]}}, "weights of")
        (tmp_path / "junk.ckpt").write_bytes(b"not a checkpoint")
        with pytest.raises(FormatError, match="unreadable"):
            DepthPrior.load(tmp_path / "junk.ckpt")
        with pytest.raises(FormatError, match="found none"):
            DepthPrior.load(tmp_path / "none.ckpt")


def test_training_learns_on_its_samples(tiny_dataset, tmp_path):
    cfg = PriorTrainConfig(epochs=40, batch_size=4, val_fraction=0.25, channels=(8, 16),
                           input_size=16, lr=5e-3)  # fmt: skip
    rep = train_prior(tiny_dataset, tmp_path / "p.ckpt", cfg)
    assert (rep.n_train, rep.n_val) == (6, 2)
    m = rep.val
    assert m["train_height_mae"] < 0.8 * m["train_inflate_height_mae"]
    meta = DepthPrior.load(tmp_path / "p.ckpt").meta
    assert meta["dataset"]["fingerprint"] == CFG.fingerprint()
    assert meta["settings"]["epochs"] == 40 and meta["torchrecon"]


@pytest.mark.slow
def test_cli_train_and_surface_init(tiny_dataset, tmp_path, capsys):
    ckpt = tmp_path / "p.ckpt"
    assert main(["train-prior", str(tiny_dataset), "--out", str(ckpt), "--epochs", "2",
                 "--set", "channels=[8, 16]", "--set", "input_size=16", "--set", "max_samples=5",
                 "--quiet", "--threads", "1"]) == 0  # fmt: skip
    assert "train-prior: 5 train + 0 val samples, 2 epochs" in capsys.readouterr().out
    assert json.loads((tmp_path / "settings.json").read_text())["command"] == "train-prior"
    assert main(["train-prior", str(tiny_dataset), "--out", str(ckpt), "--quiet"]) == 2
    assert "exists" in capsys.readouterr().err
    # surface --init prior:CKPT starts PNC from the prior (a short schedule)
    views = sample_views(OnTheFlyDataset(CFG, 8)[5], CFG, torch.float32)
    views[0].save(tmp_path / "front.npz")
    views[1].save(tmp_path / "back.npz")
    out = tmp_path / "surf"
    argv = ["surface", str(tmp_path / "front.npz"), str(tmp_path / "back.npz"), "--out",
            str(out), "--quiet", "--scale", "0.05", "--set", "strides=[2, 1]",
            "--set", "iters=[20, 10]", "--set", "search_rounds=0", "--set", "refine_levels=[]"]  # fmt: skip
    assert main([*argv, "--init", f"prior:{ckpt}"]) == 0
    doc = json.loads((out / "settings.json").read_text())
    assert doc["settings"]["init"] == f"prior:{ckpt}"
    assert doc["settings"]["config"]["init"] == "inflate"  # the field is not the prior
    capsys.readouterr()
    assert main([*argv, "--overwrite", "--init", f"prior:{tmp_path / 'missing.ckpt'}"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "missing.ckpt" in err
    with pytest.raises(SystemExit):
        main([*argv, "--init", "prior:"])
