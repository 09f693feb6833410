"""A learned gate on the matched candidates: logistic regression on their physical features.

The six checks of :mod:`torchrecon.tof.checks` each compare one score with a threshold set from
the noise of an opaque surface. A candidate that passes all six can still be a mismatch (a dark
square of a checker table aligned onto a piece of a glass's shadow in view 2). This module
weighs the same scores together with what the match and the segmentation measured, learned on
generated scene families only (no downloaded weights):

=================== ==========================================================================
feature             measurement
=================== ==========================================================================
``log_offset``      check 1, mean reprojection offset (px), log
``log_rotation``    check 2, in-plane rotation (deg), log
``log_scale``       check 3, median depth-factor change, log
``between``         check 4, fraction triangulated 1 cm in front of the measurement
``log_plane_angle`` check 5 (deg), log
``log_twist``       check 6 (deg, clipped at 180), log
``twist_ok``        1 when the twist is below ``twist_max`` (60 deg: above it, a mismatch); with
                    ``twist_ok_about_normal`` taken on the turn about the table's normal, the
                    value the pipeline tests the bound on
``ecc``             correlation of the alignment into view 2 (-1..1)
``corr_fraction``   correspondences / candidate area (how much of the region was paired)
``mean_ratio``      mean enhanced amplitude (about the two-pass transmittance of a glass)
``solidity``        area / convex-hull area of the region
``valid_fraction``  fraction of the region with a valid 3D point
``log_area``        region area (px), log
=================== ==========================================================================

The classifier (:class:`CandidateClassifier`) standardises the features and applies one linear
layer and a sigmoid: ``p = sigmoid(w . (x - mean) / std + b)``. It is trained by
:func:`train_classifier` (L-BFGS on the weighted cross-entropy, negatives weighted
``weight_negative`` times, an L2 penalty; deterministic for a seed) and its 40 numbers are kept
in the settings (section ``classify`` of ``configs/tof/thresholds.yaml``, written by
``python tools/bench_tof.py --train-classifier``); :class:`ClassifierParams` says how the
pipeline uses it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch

from torchrecon.config import Settings, setting
from torchrecon.errors import FormatError, ShapeError
from torchrecon.shape_check import check_shape

FEATURE_NAMES = (
    "log_offset",
    "log_rotation",
    "log_scale",
    "between",
    "log_plane_angle",
    "log_twist",
    "twist_ok",
    "ecc",
    "corr_fraction",
    "mean_ratio",
    "solidity",
    "valid_fraction",
    "log_area",
)


def candidate_features(
    scores: dict[str, float],
    ecc: float,
    n_correspondences: int,
    area: int,
    mean_ratio: float,
    solidity: float,
    valid_fraction: float,
    twist_max: float = 60.0,
    twist_bound: float = math.nan,
) -> list[float]:
    """The ``F = len(FEATURE_NAMES)`` features of one matched candidate, in that order.

    Args:
        scores: ``{check name: score}`` of the six checks.
        ecc: correlation of the alignment into view 2 (NaN counts as 0).
        n_correspondences: pixels paired by the match. area: region pixels.
        mean_ratio, solidity, valid_fraction: of the view-1 candidate (:class:`Candidate`).
        twist_max: the twist check's upper bound (degrees).
        twist_bound: the value the bound is tested on (the turn about the table's normal,
            degrees); when finite, ``twist_ok`` is taken on it instead of the 3D twist.

    Returns:
        ``F`` floats, every one finite.
    """

    def lg(x: float, lo: float) -> float:
        return math.log(max(x, lo)) if math.isfinite(x) else math.log(lo)

    tw = scores["twist"]
    tw = 180.0 if not math.isfinite(tw) else min(tw, 180.0)
    ok = twist_bound < twist_max if math.isfinite(twist_bound) else tw < twist_max
    return [
        lg(scores["offset"], 1e-3),
        lg(scores["rotation"], 1e-3),
        lg(scores["scale"], 1e-4),
        scores["between"] if math.isfinite(scores["between"]) else 0.0,
        lg(scores["plane_angle"], 1e-3),
        lg(tw, 1e-3),
        float(ok),
        ecc if math.isfinite(ecc) else 0.0,
        n_correspondences / max(area, 1),
        mean_ratio if math.isfinite(mean_ratio) else 1.0,
        solidity,
        valid_fraction,
        math.log(max(area, 1)),
    ]


@dataclass
class ClassifierParams(Settings):
    """The learned gate (``configs/tof/thresholds.yaml`` section ``classify``).

    Empty weights (the default) turn it off: a candidate is then transparent when it passes the
    six checks. With weights, a matched candidate is transparent when its probability is at
    least ``min_probability`` and it passes the two checks that measure directly that its points
    are not where the surface is: ``offset`` (the region moved off the place its points predict
    in view 2; an opaque surface stays within the 2 px its correspondences are paired within) and
    ``between`` (a majority of its correspondences triangulate in front of the measurement; an
    opaque surface's triangulate onto it), with a twist below ``twist_max`` (a larger one is a
    mismatch). The thresholds of ``rotation``, ``scale``, ``plane_angle`` and ``twist`` are
    then not applied: those scores enter through the classifier only.
    """

    min_probability: float = setting(0.3, "lowest probability called transparent", min=0, max=1)
    mean: tuple[float, ...] = setting((), "feature means (standardisation)")
    std: tuple[float, ...] = setting((), "feature standard deviations", gt=0)
    weight: tuple[float, ...] = setting((), "weights of the standardised features")
    bias: float = setting(0.0, "intercept")
    twist_ok_about_normal: bool = setting(
        False,
        "take the feature twist_ok on the value the twist's bound is tested on (the turn about "
        "the table's normal with checks.twist_max_about_normal) instead of the 3D twist; the "
        "weights must have been trained so",
    )
    info: dict[str, Any] = setting(doc="how it was trained (kept verbatim)", default_factory=dict)

    def validate(self) -> None:
        n = {len(self.mean), len(self.std), len(self.weight)}
        if n != {0} and n != {len(FEATURE_NAMES)}:
            raise FormatError(
                f"expected mean, std and weight of {len(FEATURE_NAMES)} values each "
                f"({', '.join(FEATURE_NAMES)}) or all empty, found {len(self.mean)}, "
                f"{len(self.std)} and {len(self.weight)}"
            )

    @property
    def enabled(self) -> bool:
        return len(self.weight) == len(FEATURE_NAMES)


def gate_accepts(
    probability: float,
    offset_passed: bool,
    between_passed: bool,
    twist: float,
    params: ClassifierParams,
    twist_max: float = 60.0,
) -> bool:
    """The learned gate's verdict on one matched candidate (see :class:`ClassifierParams`)."""
    return bool(
        probability >= params.min_probability
        and offset_passed
        and between_passed
        and math.isfinite(twist)
        and twist < twist_max
    )


@dataclass
class CandidateClassifier:
    """Logistic regression on :data:`FEATURE_NAMES`.

    Attributes:
        mean, std: ``(F,)`` standardisation of the features.
        weight: ``(F,)``; bias: the intercept.
    """

    mean: torch.Tensor
    std: torch.Tensor
    weight: torch.Tensor
    bias: float

    def probability(self, x: torch.Tensor) -> torch.Tensor:
        """``(N,)`` probability of "transparent" of features ``x (N, F)`` (dtype/device of ``x``)."""
        check_shape(x, f"N {len(FEATURE_NAMES)}", "features")
        m, s, w = (t.to(x) for t in (self.mean, self.std, self.weight))
        return torch.sigmoid(((x - m) / s) @ w + self.bias)

    def to_params(
        self, min_probability: float = 0.3, info: dict[str, Any] | None = None
    ) -> ClassifierParams:
        """The settings section holding this classifier."""
        return ClassifierParams(
            min_probability=min_probability,
            mean=tuple(float(v) for v in self.mean),
            std=tuple(float(v) for v in self.std),
            weight=tuple(float(v) for v in self.weight),
            bias=float(self.bias),
            info=dict(info or {}),
        )

    @classmethod
    def from_params(cls, p: ClassifierParams) -> CandidateClassifier:
        if not p.enabled:
            raise FormatError("classify: no weights (the learned gate is off)")
        t = [torch.tensor(v, dtype=torch.float64) for v in (p.mean, p.std, p.weight)]
        return cls(*t, float(p.bias))


def train_classifier(
    x: torch.Tensor,
    y: torch.Tensor,
    weight_negative: float = 10.0,
    l2: float = 1e-2,
    seed: int = 0,
) -> CandidateClassifier:
    """Fit the logistic regression.

    Args:
        x: ``(N, F)`` features. y: ``(N,)`` 1 for transparent, 0 for opaque or background.
        weight_negative: weight of a negative in the loss (a false positive costs more).
        l2: penalty on the weights (standardised features).
        seed: seeds the initial weights (the fit is then deterministic).

    Returns:
        The classifier (float64, on ``x``'s device).
    """
    dims = check_shape(x, f"N {len(FEATURE_NAMES)}", "features")
    check_shape(y, "N", "labels", dims=dims)
    if not (bool((y > 0.5).any()) and bool((y < 0.5).any())):
        raise ShapeError("train_classifier: expected positives and negatives, found one class")
    xd, yd = x.to(torch.float64), y.to(torch.float64)
    mean = xd.mean(0)
    std = xd.std(0).clamp_min(1e-6)
    xn = (xd - mean) / std
    g = torch.Generator(device="cpu").manual_seed(seed)
    w = (0.01 * torch.randn(xd.shape[1], generator=g, dtype=torch.float64)).to(xd.device)
    w.requires_grad_(True)
    b = torch.zeros((), dtype=torch.float64, device=xd.device, requires_grad=True)
    sw = torch.where(yd > 0.5, torch.ones_like(yd), torch.full_like(yd, weight_negative))
    opt = torch.optim.LBFGS([w, b], max_iter=500, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        z = xn @ w + b
        loss = (
            sw * torch.nn.functional.binary_cross_entropy_with_logits(z, yd, reduction="none")
        ).mean() + l2 * (w * w).sum()
        loss.backward()
        return loss

    opt.step(closure)
    return CandidateClassifier(mean.detach(), std.detach(), w.detach(), float(b.detach()))


__all__ = [
    "FEATURE_NAMES",
    "candidate_features",
    "ClassifierParams",
    "gate_accepts",
    "CandidateClassifier",
    "train_classifier",
]
