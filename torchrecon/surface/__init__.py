"""torchrecon.surface: both surfaces of a refractive object and its IOR from ray-ray
correspondences of a front and a back view (position-normal consistency, CVPR 2016)."""

from torchrecon.surface.correspondences import RayCorrespondences
from torchrecon.surface.denoise import local_polynomial_fit
from torchrecon.surface.from_capture import correspondences_from_capture
from torchrecon.surface.pnc import (
    CoupledTerms,
    PNCConfig,
    PNCLevel,
    coupled_energy,
    coupled_terms,
    global_search,
    initial_depths,
    intersect_depth_map,
    pnc_term,
    reconstruct,
    reconstruct_pairs,
    refine_ior,
    refine_ior_secant,
    sample_grid,
    single_view_energy,
    smoothness,
    snell_normals_path,
)
from torchrecon.surface.result import SurfaceResult

__all__ = [
    "RayCorrespondences",
    "SurfaceResult",
    "correspondences_from_capture",
    "PNCConfig",
    "PNCLevel",
    "CoupledTerms",
    "reconstruct",
    "reconstruct_pairs",
    "coupled_energy",
    "coupled_terms",
    "single_view_energy",
    "global_search",
    "refine_ior",
    "refine_ior_secant",
    "local_polynomial_fit",
    "initial_depths",
    "intersect_depth_map",
    "pnc_term",
    "sample_grid",
    "smoothness",
    "snell_normals_path",
]
