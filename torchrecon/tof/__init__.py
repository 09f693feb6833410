"""ToF detection and reconstruction of transparent objects from two views (ICRA 2011 paper).

``segment`` finds dark candidate regions, ``match`` aligns each into the second view, ``checks``
runs the six inconsistency checks, ``reconstruct`` triangulates a blob and fits an upright
cylinder, ``pipeline.detect`` runs them all. ``frame.ToFFrame`` is the on-disk frame format.
"""

from torchrecon.tof.checks import CHECK_NAMES, CheckResult, CheckThresholds, run_checks
from torchrecon.tof.match import Match, MatchParams, match_candidate
from torchrecon.tof.pipeline import (
    STAGES,
    Detection,
    DetectionResult,
    ToFConfig,
    default_config_path,
    detect,
    load_config,
)
from torchrecon.tof.reconstruct import (
    Cylinder,
    ReconstructParams,
    blob_triangulation,
    fit_upright_cylinder,
)
from torchrecon.tof.segment import Candidate, Segmentation, SegmentParams, segment
from torchrecon.tof_frame import ToFFrame, load_pose, save_pose

__all__ = [
    "CHECK_NAMES",
    "CheckResult",
    "CheckThresholds",
    "run_checks",
    "ToFFrame",
    "load_pose",
    "save_pose",
    "Match",
    "MatchParams",
    "match_candidate",
    "STAGES",
    "Detection",
    "DetectionResult",
    "ToFConfig",
    "default_config_path",
    "detect",
    "load_config",
    "Cylinder",
    "ReconstructParams",
    "blob_triangulation",
    "fit_upright_cylinder",
    "Candidate",
    "SegmentParams",
    "Segmentation",
    "segment",
]
