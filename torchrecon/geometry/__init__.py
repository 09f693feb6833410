"""Shared batched geometry: cameras, rigid transforms, optics, normals, triangulation."""

from torchrecon.geometry.cameras import PinholeCamera, stratified_offsets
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

__all__ = [
    "PinholeCamera",
    "stratified_offsets",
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
