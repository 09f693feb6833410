"""torchrecon.fullmodel: the full 3D model of a transparent object from a turntable capture.

Built so far: the visual hull (:mod:`torchrecon.fullmodel.hull`). Point consolidation,
silhouette and refraction consistency and the final mesh are still to come
(docs/fullmodel.md).
"""

from torchrecon.fullmodel.hull import (
    VisualHull,
    VoxelGrid,
    carve,
    hull_mesh,
    reprojection_iou,
    visual_hull,
)

__all__ = ["VoxelGrid", "VisualHull", "carve", "visual_hull", "reprojection_iou", "hull_mesh"]
