"""torchrecon.fullmodel: the full 3D model of a transparent object from a turntable capture.

Built so far: the inputs (:mod:`torchrecon.fullmodel.inputs`: views in memory, a views folder,
the DRT/NeTO HDF5 importer), the visual hull (:mod:`torchrecon.fullmodel.hull`), point
consolidation (:mod:`torchrecon.fullmodel.consolidate`) and silhouette consistency
(:mod:`torchrecon.fullmodel.silhouette`). Refraction consistency, the outer loop over the three
and the final mesh are still to come (docs/fullmodel.md).
"""

from torchrecon.fullmodel.consolidate import (
    ConsolidateSettings,
    ConsolidationResult,
    consolidate,
    consolidation_energy,
    knn_graph,
)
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
    read_drt_h5,
    read_views_folder,
    write_views_folder,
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
    "ConsolidateSettings",
    "ConsolidationResult",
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
