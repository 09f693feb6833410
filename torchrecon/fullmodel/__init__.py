"""torchrecon.fullmodel: the full 3D model of a transparent object from a turntable capture.

The inputs (:mod:`torchrecon.fullmodel.inputs`: views in memory, a views folder, the DRT/NeTO
HDF5 importer), the visual hull (:mod:`torchrecon.fullmodel.hull`), point clouds per view pair
(:mod:`torchrecon.fullmodel.pairs`), noisy pair points smoothed where their measured noise
asks for it (:mod:`torchrecon.fullmodel.denoise`), point consolidation
(:mod:`torchrecon.fullmodel.consolidate`), silhouette consistency
(:mod:`torchrecon.fullmodel.silhouette`), refraction consistency
(:mod:`torchrecon.fullmodel.refraction`), the outer loop over the three
(:mod:`torchrecon.fullmodel.pipeline`) and the final mesh (:mod:`torchrecon.fullmodel.mesh`);
docs/fullmodel.md says what each reaches.
"""

from torchrecon.fullmodel.consolidate import (
    ConsolidateSettings,
    ConsolidationResult,
    consolidate,
    consolidation_energy,
    knn_graph,
)
from torchrecon.fullmodel.denoise import PointDenoiseSettings, denoise_pair_points, pair_noise
from torchrecon.fullmodel.hull import (
    VisualHull,
    VoxelGrid,
    carve,
    hull_mesh,
    reprojection_iou,
    visual_hull,
)
from torchrecon.fullmodel.inputs import (
    TurntableViews,
    read_capture_views,
    read_drt_h5,
    read_views_folder,
    write_views_folder,
)
from torchrecon.fullmodel.mesh import MeshSettings, export_mesh, final_mesh, write_previews
from torchrecon.fullmodel.pairs import PairPoints, PairSettings, pair_point_clouds, select_pairs
from torchrecon.fullmodel.pipeline import FullModelResult, FullModelSettings, reconstruct_full
from torchrecon.fullmodel.refraction import (
    RefractionSettings,
    refraction_consistency,
    refraction_energy,
)
from torchrecon.fullmodel.silhouette import (
    SilhouetteResult,
    SilhouetteSettings,
    boundary_distance_maps,
    silhouette_consistency,
)
from torchrecon.fullmodel.simulated import (
    TURNTABLE_SHAPES,
    SimulatedTurntable,
    simulate_turntable,
    turntable_scene_path,
)

__all__ = [
    "FullModelSettings",
    "FullModelResult",
    "reconstruct_full",
    "PairSettings",
    "PairPoints",
    "pair_point_clouds",
    "select_pairs",
    "RefractionSettings",
    "refraction_consistency",
    "refraction_energy",
    "MeshSettings",
    "final_mesh",
    "export_mesh",
    "write_previews",
    "VoxelGrid",
    "VisualHull",
    "carve",
    "visual_hull",
    "reprojection_iou",
    "hull_mesh",
    "TurntableViews",
    "write_views_folder",
    "read_views_folder",
    "read_drt_h5",
    "read_capture_views",
    "ConsolidateSettings",
    "ConsolidationResult",
    "PointDenoiseSettings",
    "denoise_pair_points",
    "pair_noise",
    "consolidate",
    "consolidation_energy",
    "knn_graph",
    "SilhouetteSettings",
    "SilhouetteResult",
    "boundary_distance_maps",
    "silhouette_consistency",
    "SimulatedTurntable",
    "simulate_turntable",
    "TURNTABLE_SHAPES",
    "turntable_scene_path",
]
