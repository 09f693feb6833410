"""torchrecon.prior: a learned starting point for the surface stage (docs/learning.md).

A small U-Net (:class:`PriorUNet`, plain torch) maps a view pair's correspondences and
silhouettes (:func:`pair_features`) to the front/back depth maps and the IOR PNC starts from
(:func:`prior_config`: the IOR search narrowed about the prior's IOR);
:func:`train_prior` trains it on a ``torchrecon.data`` dataset folder on CPU and writes a
checkpoint (weights, settings, version, architecture) that :class:`DepthPrior` reads back.
PNC stays the judge: the prior only changes where the optimisation starts.
"""

from torchrecon.prior.features import CHANNELS, FEATURE_VERSION, heights_to_depths, pair_features
from torchrecon.prior.model import DepthPrior, PriorStart, prior_depths
from torchrecon.prior.net import PriorUNet
from torchrecon.prior.schedule import PriorSchedule, prior_config, search_width
from torchrecon.prior.train import PriorTrainConfig, TrainReport, train_prior

__all__ = [
    "CHANNELS",
    "FEATURE_VERSION",
    "DepthPrior",
    "PriorStart",
    "PriorUNet",
    "PriorSchedule",
    "PriorTrainConfig",
    "TrainReport",
    "pair_features",
    "heights_to_depths",
    "prior_depths",
    "prior_config",
    "search_width",
    "train_prior",
]
