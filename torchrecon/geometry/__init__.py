"""Shared batched geometry: cameras, rigid transforms, optics, normals, triangulation."""

from torchrecon.geometry.cameras import (
    PinholeCamera,
    intrinsics_from_pixel_corner,
    intrinsics_matrix,
    intrinsics_params,
    intrinsics_to_pixel_corner,
    stratified_offsets,
)
from torchrecon.geometry.normals import (
    depth_to_points,
    knn_indices,
    pca_normals_grid,
    pca_normals_points,
    smallest_eigenvector,
)
from torchrecon.geometry.optics import (
    face_against,
    fresnel_transmittance,
    reflect,
    refract,
    snell_normal,
)
from torchrecon.geometry.transforms import (
    axis_angle_to_matrix,
    is_rigid,
    look_at,
    matrix_to_axis_angle,
    se3_from_rt,
    se3_inverse,
    transform_directions,
    transform_points,
)
from torchrecon.geometry.triangulate import (
    closest_point_between_rays,
    ray_plane_intersection,
    triangulate_dlt,
)
from torchrecon.geometry.turntable import TurntableAxis

__all__ = [
    "PinholeCamera",
    "TurntableAxis",
    "stratified_offsets",
    "intrinsics_matrix",
    "intrinsics_params",
    "intrinsics_from_pixel_corner",
    "intrinsics_to_pixel_corner",
    "depth_to_points",
    "knn_indices",
    "pca_normals_grid",
    "pca_normals_points",
    "smallest_eigenvector",
    "closest_point_between_rays",
    "ray_plane_intersection",
    "triangulate_dlt",
    "face_against",
    "fresnel_transmittance",
    "reflect",
    "refract",
    "snell_normal",
    "axis_angle_to_matrix",
    "is_rigid",
    "look_at",
    "matrix_to_axis_angle",
    "se3_from_rt",
    "se3_inverse",
    "transform_directions",
    "transform_points",
]
