"""The hybrid prior: features, network, checkpoints (and their refusals), training, CLI."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import replace

import pytest
import torch

from torchrecon.cli import main
from torchrecon.data import DatasetConfig, OnTheFlyDataset, make_dataset, make_sample, sample_views
from torchrecon.errors import FormatError, ShapeError
from torchrecon.prior import (
    CHANNELS,
    DepthPrior,
    PriorSchedule,
    PriorStart,
    PriorTrainConfig,
    PriorUNet,
    pair_features,
    prior_config,
    search_width,
    train_prior,
)
from torchrecon.prior.features import depths_to_heights, heights_to_depths
from torchrecon.prior.schedule import DEFAULT_WIDTH, MIN_WIDTH, WIDTH_PER_ERROR
from torchrecon.surface import initial_depths
from torchrecon.surface.pnc import PNCConfig, reconstruct

NARROW = PriorSchedule(search_inner_scale=1.0, iters_scale=1.0, refine_inner_scale=1.0,
                       refine_levels=None)  # fmt: skip  # only the narrowed IOR search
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
    with pytest.raises(ShapeError, match="expected an IOR head, found a depth-only"):
        net.forward_with_ior(x)
    # the IOR head: one value in (0, 1) per sample, the middle before training
    net = PriorUNet(14, (8, 16, 32), ior_head=True)
    h, t = net.forward_with_ior(x)
    assert torch.equal(h, x[:, [2, 9]]) and torch.equal(net(x), h)
    assert t.shape == (3,) and torch.equal(t, torch.full((3,), 0.5))
    for q in net.parameters():
        q.data.normal_(0, 0.3)
    t = net.forward_with_ior(x)[1]
    assert ((t > 0) & (t < 1)).all() and t.std() > 0  # a function of the input
    t.sum().backward()
    assert net.ior_branch[0][0].weight.grad.abs().sum() > 0
    assert net.down[0][0].weight.grad is None  # its own branch: the depths train alone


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

        refused({"version": 3}, "expected prior checkpoint version 1 or 2, found 3")
        refused({"format": "x"}, "expected format 'torchrecon.prior'")
        refused({"architecture": {**doc["architecture"], "name": "resnet"}}, "architecture")
        refused({"architecture": {**doc["architecture"], "feature_version": 0}}, "another")
        refused({"architecture": {**doc["architecture"], "channels": [8, 32]}}, "weights of")
        (tmp_path / "junk.ckpt").write_bytes(b"not a checkpoint")
        with pytest.raises(FormatError, match="unreadable"):
            DepthPrior.load(tmp_path / "junk.ckpt")
        with pytest.raises(FormatError, match="found none"):
            DepthPrior.load(tmp_path / "none.ckpt")

    def test_ior_head_round_trip_and_version_1(self, views, tmp_path):
        p = DepthPrior.new((8, 16), 16, ior_range=(1.4, 1.7))
        start = p.predict_start(views)
        assert start.ior == pytest.approx(1.55)  # untrained: the middle of the range
        torch.manual_seed(1)
        for q in p.net.parameters():
            q.data.normal_(0, 0.1)
        start = p.predict_start(views)
        assert 1.4 < start.ior < 1.7 and start.ior != pytest.approx(1.55, abs=1e-6)
        assert start.depths.dtype == views[0].in_point.dtype
        path = tmp_path / "p.ckpt"
        p.save(path)
        q = DepthPrior.load(path)
        assert q.has_ior and q.ior_range == (1.4, 1.7) and q.meta["version"] == 2
        again = q.predict_start(views)
        assert again.ior == start.ior and torch.equal(again.depths, start.depths)
        doc = torch.load(path, weights_only=True)
        for bad in ([1.7, 1.4], [1.4], "x", [0.5, 1.2]):
            torch.save({**doc, "architecture": {**doc["architecture"], "ior_range": bad}},
                       tmp_path / "bad.ckpt")  # fmt: skip
            with pytest.raises(FormatError, match="expected an IOR range"):
                DepthPrior.load(tmp_path / "bad.ckpt")
        # a version 1 checkpoint (before the IOR head) is read as a depth-only prior
        d = DepthPrior.new((8, 16), 16)
        for w in d.net.parameters():
            w.data.normal_(0, 0.05)
        d.save(tmp_path / "d.ckpt")
        v1 = torch.load(tmp_path / "d.ckpt", weights_only=True)
        arch = {k: v for k, v in v1["architecture"].items() if k not in ("ior_head", "ior_range")}
        torch.save({**v1, "version": 1, "architecture": arch}, tmp_path / "v1.ckpt")
        old = DepthPrior.load(tmp_path / "v1.ckpt")
        assert not old.has_ior and old.meta["version"] == 1
        s1 = old.predict_start(views)
        assert s1.ior is None and torch.equal(s1.depths, d.predict(views))
        # an IOR head's weights in a version 1 checkpoint do not fit a depth-only network
        torch.save({**doc, "version": 1}, tmp_path / "v1bad.ckpt")
        with pytest.raises(FormatError, match="weights of"):
            DepthPrior.load(tmp_path / "v1bad.ckpt")


class TestPriorConfig:
    def test_narrowed_search(self):
        base = PNCConfig()
        start = PriorStart(torch.zeros(2, 4, 4), 1.52)
        cfg, info = prior_config(base, start, 0.02, schedule=NARROW)
        assert (cfg.ior_init, cfg.search_ior, cfg.search_rounds) == (1.52, 0.02, 2)
        assert info == {"ior": 1.52, "set": {"ior_init": 1.52, "search_ior": 0.02,
                                             "search_rounds": 2}}  # fmt: skip
        assert cfg.refine_ior == base.refine_ior and cfg.iters == base.iters
        # never wider, nor more rounds, than the settings; fields the user set are kept
        narrow = replace(base, search_rounds=1, search_ior=0.01)
        cfg, _ = prior_config(narrow, start, 0.05, schedule=NARROW)
        assert (cfg.search_ior, cfg.search_rounds) == (0.01, 1)
        cfg, info = prior_config(base, start, 0.02, keep={"ior_init", "search_rounds"})
        assert (cfg.ior_init, cfg.search_rounds, cfg.search_ior) == (1.4, 3, 0.02)
        # kept inside ior_range; unchanged for a depth-only prior or a fixed IOR
        cfg, _ = prior_config(replace(base, ior_range=(1.3, 1.5)), start, 0.02)
        assert 1.49 < cfg.ior_init < 1.5
        assert prior_config(base, PriorStart(start.depths, None), 0.02)[0] == base
        fixed = replace(base, estimate_ior=False)
        assert prior_config(fixed, start, 0.02) == (fixed, {"ior": 1.52, "set": {}})

    def test_default_schedule(self):
        # surface --init prior: cuts what the prior's start makes unnecessary (docs/learning.md)
        base = PNCConfig()
        cfg, info = prior_config(base, PriorStart(torch.zeros(2, 4, 4), 1.52), 0.06)
        assert cfg.search_rounds == 2 and cfg.search_inner == base.search_inner // 2
        assert cfg.iters == tuple(round(i / 3) for i in base.iters)
        assert cfg.refine_inner == base.refine_inner // 3 and cfg.refine_levels == (-2,)
        # the energy is not touched: only where PNC starts and how long it runs
        same = ("smooth_weight", "smooth_order", "window", "pca_min_valid", "denoise_window",
                "denoise_degree", "ior_range", "strides", "estimate_ior")  # fmt: skip
        assert all(getattr(cfg, k) == getattr(base, k) for k in same)
        assert set(info["set"]) <= {f.name for f in dataclasses.fields(PNCConfig)}

    def test_schedule_scales_the_counts(self):
        base = PNCConfig()
        start = PriorStart(torch.zeros(2, 4, 4), 1.52)
        sch = PriorSchedule(search_rounds=1, search_inner_scale=0.5, iters_scale=1 / 3,
                            refine_inner_scale=0.25, refine_levels=(-2,))  # fmt: skip
        cfg, info = prior_config(base, start, 0.02, schedule=sch)
        assert cfg.search_rounds == 1 and cfg.search_inner == round(base.search_inner / 2)
        assert cfg.iters == tuple(round(i / 3) for i in base.iters)
        assert cfg.refine_inner == round(base.refine_inner / 4) and cfg.refine_levels == (-2,)
        assert set(info["set"]) == {"ior_init", "search_ior", "search_rounds", "search_inner",
                                    "iters", "refine_inner", "refine_levels"}  # fmt: skip
        # the scales act on the settings' own counts (at least 1 each); kept fields stay
        mine = replace(base, iters=(2, 3, 1), refine_inner=7)
        cfg, info = prior_config(mine, start, 0.02, keep={"refine_inner"}, schedule=sch)
        assert (
            cfg.iters == (1, 1, 1) and cfg.refine_inner == 7 and "refine_inner" not in info["set"]
        )
        # no change at all for a depth-only prior or a fixed IOR, whatever the schedule
        assert prior_config(base, PriorStart(start.depths, None), 0.02, schedule=sch)[0] == base
        with pytest.raises(FormatError, match="iters_scale"):
            PriorSchedule(iters_scale=0.0)

    def test_search_width_from_the_checkpoint(self):
        p = DepthPrior.new((8, 16), 16, ior_range=(1.4, 1.7))
        assert search_width(p) == DEFAULT_WIDTH  # no validation figure
        p.meta = {"metrics": {"val_ior_mae": 0.012}}
        assert search_width(p) == pytest.approx(WIDTH_PER_ERROR * 0.012)
        p.meta = {"metrics": {"val_ior_mae": 0.001}}
        assert search_width(p) == MIN_WIDTH


@pytest.mark.slow
def test_pnc_recovers_from_a_prior_ior_off_by_005():
    """PNC stays the judge: from an IOR 0.05 off, the default schedule of a prior start (the
    narrowed search, a width of 0.03 (the one of a prior with a 0.012 validation error) or
    0.06 (the checkpoint of docs/learning.md), the counts cut) brings it back near the truth
    (exact data, 48 x 48); without the search it stays where the prior put it."""
    cfg = DatasetConfig(size=48, noise_px=(0.0, 0.0), ior=(1.5, 1.5),
                        families=("superquadric", "waves"))  # fmt: skip
    views = sample_views(make_sample(cfg, 0), cfg, torch.float64)
    # the schedule cuts these to iters (40, 20), search_inner 20, refine_inner 20 on stride 2
    base = PNCConfig(strides=(2, 1), iters=(120, 60), search_inner=40, refine_inner=60,
                     denoise_window=0)  # fmt: skip
    D0, _ = initial_depths(views, "inflate")
    for off, width in ((0.05, 0.03), (-0.05, 0.03), (0.05, 0.06)):
        c, info = prior_config(base, PriorStart(D0, 1.5 + off), width)
        assert info["set"]["search_rounds"] == 2 and c.iters == (40, 20)
        assert abs(reconstruct(views, c, init_depths=D0).ior - 1.5) < 0.02
    still = replace(c, search_rounds=0, refine_levels=())
    assert abs(reconstruct(views, still, init_depths=D0).ior - 1.55) < 1e-6


def test_training_learns_on_its_samples(tiny_dataset, tmp_path):
    cfg = PriorTrainConfig(epochs=40, batch_size=4, val_fraction=0.25, channels=(8, 16),
                           input_size=16, lr=5e-3)  # fmt: skip
    rep = train_prior(tiny_dataset, tmp_path / "p.ckpt", cfg)
    assert (rep.n_train, rep.n_val) == (6, 2)
    m = rep.val
    assert m["train_height_mae"] < 0.8 * m["train_inflate_height_mae"]
    # the IOR head learns the IORs of its samples (the dataset's range bounds it)
    assert m["train_ior_mae"] < 0.5 * m["train_mid_ior_mae"]
    p = DepthPrior.load(tmp_path / "p.ckpt")
    meta = p.meta
    assert p.ior_range == CFG.ior and meta["architecture"]["ior_head"] is True
    assert meta["dataset"]["fingerprint"] == CFG.fingerprint()
    assert meta["settings"]["epochs"] == 40 and meta["torchrecon"]
    # without the IOR loss, or on a dataset of one IOR: a depth-only prior
    rep = train_prior(tiny_dataset, tmp_path / "d.ckpt", replace(cfg, epochs=1, ior_weight=0.0))
    assert not DepthPrior.load(tmp_path / "d.ckpt").has_ior and "train_ior_mae" not in rep.val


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
    # the prior set the starting IOR, the search's width and the counts of its schedule; the
    # rounds, levels and iterations the user set (--set, --scale) stay
    prior = doc["settings"]["prior"]
    assert 1.4 <= prior["ior"] <= 1.7 and prior["version"] == 2
    assert set(prior["set"]) == {"ior_init", "search_ior", "search_inner", "refine_inner"}
    assert doc["settings"]["config"]["iters"] == [1, 1]  # --scale 0.05 of --set iters
    assert doc["settings"]["config"]["refine_levels"] == []
    assert doc["settings"]["config"]["ior_init"] == pytest.approx(prior["ior"], abs=1e-3)
    assert doc["settings"]["config"]["search_rounds"] == 0
    assert f"start from the prior {ckpt}: depths, ior" in capsys.readouterr().out
    # the schedule's own counts where the user set none (tuples printed as such)
    rest = argv[: argv.index("--scale")]
    assert main([*rest, "--overwrite", "--init", f"prior:{ckpt}", "--set", "search_rounds=0",
                 "--set", "strides=[2, 1]", "--set", "iters=[20, 10]"]) == 0  # fmt: skip
    assert "search_inner 20, refine_inner 20, refine_levels (-2,)" in capsys.readouterr().out
    doc = json.loads((out / "settings.json").read_text())["settings"]["config"]
    assert (doc["iters"], doc["refine_levels"], doc["refine_inner"]) == ([20, 10], [-2], 20)
    capsys.readouterr()
    assert main([*argv, "--overwrite", "--init", f"prior:{tmp_path / 'missing.ckpt'}"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "missing.ckpt" in err
    with pytest.raises(SystemExit):
        main([*argv, "--init", "prior:"])


def test_surface_pairs_refuse_a_prior(tmp_path, capsys):
    # the prior starts one front/back pair: --pairs with it is refused in one line, not ignored
    rc = main(["surface", str(tmp_path), "--pairs", "0:1", "--out", str(tmp_path / "o"),
               "--init", f"prior:{tmp_path / 'p.ckpt'}", "--quiet"])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "\n" not in err and "expected --init inflate or slab" in err
