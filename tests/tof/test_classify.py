"""The learned gate: features, training, settings, and its use by the pipeline."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from tests.op_testing import OpTester, assert_close
from torchrecon.errors import FormatError, ShapeError
from torchrecon.tof.classify import (
    FEATURE_NAMES,
    CandidateClassifier,
    ClassifierParams,
    candidate_features,
    gate_accepts,
    train_classifier,
)
from torchrecon.tof.pipeline import ToFConfig, default_config_path, detect, load_config

F = len(FEATURE_NAMES)


def two_blobs(n: int = 60, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Two Gaussian clouds 4 sigma apart along a random direction: separable up to a few."""
    g = torch.Generator().manual_seed(seed)
    d = torch.randn(F, generator=g, dtype=torch.float64)
    d = d / d.norm()
    x = torch.randn(2 * n, F, generator=g, dtype=torch.float64)
    y = torch.cat([torch.ones(n), torch.zeros(n)]).to(torch.float64)
    x = x + 2.0 * (2 * y - 1)[:, None] * d
    return x, y


class TestProbability(OpTester):
    differentiable = True
    grad_inputs = (0,)

    def op(self, x):
        return self.clf.probability(x)

    @property
    def clf(self) -> CandidateClassifier:
        x, y = two_blobs()
        return train_classifier(x, y, weight_negative=1.0)

    def inputs(self, batch, device, dtype):
        x, _ = two_blobs(batch)
        return (x[:batch].to(device, dtype),)

    def expected_shapes(self, batch):
        return [(batch,)]


def test_training_separates_two_clouds_and_is_deterministic():
    x, y = two_blobs()
    a = train_classifier(x, y, weight_negative=1.0, seed=3)
    b = train_classifier(x, y, weight_negative=1.0, seed=3)
    assert_close(a.weight, b.weight, rtol=0.0, atol=0.0)
    p = a.probability(x)
    # 4 sigma apart: the Bayes error is Phi(-2) = 2.3 %; on training data at most twice that
    err = float(((p > 0.5).to(torch.float64) != y).to(torch.float64).mean())
    assert err <= 0.05
    # the weight vector points along the direction the clouds are apart
    x2, y2 = two_blobs(2000, seed=0)
    d = x2[y2 > 0.5].mean(0) - x2[y2 < 0.5].mean(0)
    w = a.weight / a.std
    assert float(torch.nn.functional.cosine_similarity(w, d, dim=0)) > 0.9


def test_weighting_the_negatives_moves_the_boundary_toward_the_positives():
    x, y = two_blobs()
    p1 = train_classifier(x, y, weight_negative=1.0).probability(x)
    p10 = train_classifier(x, y, weight_negative=10.0).probability(x)
    assert int((p10[y < 0.5] > 0.5).sum()) <= int((p1[y < 0.5] > 0.5).sum())
    assert float(p10[y > 0.5].mean()) < float(p1[y > 0.5].mean())


def test_one_class_is_refused():
    x, y = two_blobs()
    with pytest.raises(ShapeError, match="expected positives and negatives"):
        train_classifier(x, torch.ones_like(y))


def test_settings_round_trip_and_bad_lengths():
    x, y = two_blobs()
    clf = train_classifier(x, y)
    p = clf.to_params(0.4, {"note": "test"})
    assert p.enabled
    q = ClassifierParams.from_dict(p.to_dict())
    assert_close(CandidateClassifier.from_params(q).probability(x), clf.probability(x))
    assert not q.twist_ok_about_normal
    on = replace(p, twist_ok_about_normal=True)
    assert ClassifierParams.from_dict(on.to_dict()).twist_ok_about_normal
    assert not ClassifierParams().enabled
    with pytest.raises(FormatError, match=f"expected mean, std and weight of {F} values"):
        ClassifierParams(mean=(0.0,) * 3, std=(1.0,) * 3, weight=(1.0,) * 3)
    with pytest.raises(FormatError, match="no weights"):
        CandidateClassifier.from_params(ClassifierParams())


def test_features_are_finite_for_infinite_and_nan_scores():
    scores = {
        "offset": math.inf,
        "rotation": math.nan,
        "scale": 0.0,
        "between": math.nan,
        "plane_angle": 0.0,
        "twist": math.inf,
    }
    f = candidate_features(scores, math.nan, 0, 0, math.nan, 0.5, 0.9)
    assert len(f) == F and all(math.isfinite(v) for v in f)
    assert f[FEATURE_NAMES.index("twist_ok")] == 0.0


def test_twist_ok_on_the_turn_about_the_normal_when_given():
    # ``dark`` 108's glass: a 3D twist of 174.5 degrees (a half-turn about an axis in the table
    # plane, which its flat correspondences do not determine) and 15 degrees about the normal
    scores = {
        "offset": 5.0,
        "rotation": 3.0,
        "scale": 0.1,
        "between": 0.9,
        "plane_angle": 20.0,
        "twist": 174.5,
    }
    k = FEATURE_NAMES.index("twist_ok")
    as_trained = candidate_features(scores, 0.9, 300, 320, 0.5, 0.9, 1.0)
    about_normal = candidate_features(scores, 0.9, 300, 320, 0.5, 0.9, 1.0, twist_bound=15.0)
    assert as_trained[k] == 0.0 and about_normal[k] == 1.0
    # only that feature changes; a turn above the bound about the normal is a mismatch too
    assert [v for i, v in enumerate(as_trained) if i != k] == [
        v for i, v in enumerate(about_normal) if i != k
    ]
    low = dict(scores, twist=10.0)
    assert candidate_features(low, 0.9, 300, 320, 0.5, 0.9, 1.0, twist_bound=75.0)[k] == 0.0
    assert candidate_features(low, 0.9, 300, 320, 0.5, 0.9, 1.0, twist_bound=math.nan)[k] == 1.0


def test_the_pipeline_takes_twist_ok_on_the_value_its_bound_is_tested_on(glass_pair):
    # weights on twist_ok alone: the probability is sigmoid(+-1), so it says which value the
    # pipeline took the feature on; the bound is put between the glass's 3D twist and its turn
    # about the table's normal, so that the two settings must differ there
    k = FEATURE_NAMES.index("twist_ok")
    w = tuple(1.0 if i == k else 0.0 for i in range(F))
    gate = ClassifierParams(min_probability=0.0, mean=(0.5,) * F, std=(0.5,) * F, weight=w)
    cfg = load_config(default_config_path())
    assert cfg.checks.twist_max_about_normal
    first = detect(glass_pair["f1"], glass_pair["f2"], glass_pair["P"], replace(cfg, classify=gate))
    tw = [d.scores_per_check["twist"] for d in first.detections if d.scores_per_check]
    assert tw
    t = max(tw, key=lambda r: abs(r.score - r.bound_score))
    assert abs(t.score - t.bound_score) > 1e-3  # 22.00 and 21.96 degrees on this glass
    checks = replace(cfg.checks, twist_max=0.5 * (t.score + t.bound_score))
    probs = {}
    for flag in (False, True):
        c = replace(cfg, checks=checks, classify=replace(gate, twist_ok_about_normal=flag))
        res = detect(glass_pair["f1"], glass_pair["f2"], glass_pair["P"], c)
        probs[flag] = []
        for d in res.detections:
            if not d.scores_per_check:
                continue
            r = d.scores_per_check["twist"]
            ok = (r.bound_score if flag else min(r.score, 180.0)) < checks.twist_max
            assert d.probability == pytest.approx(1 / (1 + math.exp(-1.0 if ok else 1.0)))
            probs[flag].append(d.probability)
    assert probs[False] != probs[True]


def test_gate_needs_the_offset_the_between_check_and_a_twist_below_its_bound():
    p = ClassifierParams(min_probability=0.3)
    assert gate_accepts(0.5, True, True, 10.0, p)
    assert not gate_accepts(0.2, True, True, 10.0, p)
    assert not gate_accepts(0.9, False, True, 10.0, p)
    assert not gate_accepts(0.9, True, False, 10.0, p)
    assert not gate_accepts(0.9, True, True, 70.0, p)
    assert not gate_accepts(0.9, True, True, math.nan, p)


class TestPipelineGate:
    def test_the_shipped_gate_finds_the_glass_and_not_the_patch(self, glass_pair):
        cfg = load_config(default_config_path())
        assert cfg.classify.enabled, "configs/tof/thresholds.yaml holds the learned gate"
        res = detect(glass_pair["f1"], glass_pair["f2"], glass_pair["P"], cfg)
        scene = glass_pair["scene"]
        glass_id = next(i for i, o in enumerate(scene.objects) if o.transparent)
        on_glass = glass_pair["g1"].object_id == glass_id
        found = [d for d in res.transparent if int((d.region & on_glass).sum()) > 0]
        assert found and all(d.probability >= cfg.classify.min_probability for d in found)
        assert all(int((d.region & on_glass).sum()) > 0 for d in res.transparent)
        matched = [d for d in res.detections if d.scores_per_check]
        assert all(0.0 <= d.probability <= 1.0 for d in matched)
        assert all(d.to_dict()["probability"] is not None for d in matched)

    def test_a_gate_that_accepts_nothing_reports_no_transparent(self, glass_pair):
        cfg = load_config(default_config_path())
        cfg = replace(cfg, classify=replace(cfg.classify, min_probability=1.0))
        res = detect(glass_pair["f1"], glass_pair["f2"], glass_pair["P"], cfg)
        assert res.transparent == []
        assert any(d.scores_per_check for d in res.detections)

    def test_without_weights_the_six_checks_decide(self, glass_pair):
        res = detect(glass_pair["f1"], glass_pair["f2"], glass_pair["P"], ToFConfig())
        for d in res.detections:
            assert math.isnan(d.probability)
            if d.verdict == "transparent":
                assert all(c.passed for c in d.scores_per_check.values())
