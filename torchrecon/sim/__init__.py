"""The virtual lab: scenes with ground truth, a batched refractive tracer, shapes.

``load_scene(path).trace()`` gives a :class:`TraceResult` for one camera view, which renders the
camera image for any monitor image and holds the ground truth (light transport, hit points and
normals, silhouette, depth). See docs/virtual_lab.md.
"""

from torchrecon.sim.scenes import (
    Monitor,
    OpaqueObject,
    Rig,
    Scene,
    TransparentObject,
    Turntable,
    load_rig,
    load_scene,
    scene_from_dict,
)
from torchrecon.sim.shapes import (
    Box,
    Ellipsoid,
    Glass,
    Plane,
    Shape,
    Sphere,
    TriangleMesh,
    bumpy_blob,
    torus_knot,
)
from torchrecon.sim.tracer import TraceResult, trace_rays

__all__ = [
    "Monitor",
    "OpaqueObject",
    "Rig",
    "Scene",
    "TransparentObject",
    "Turntable",
    "load_rig",
    "load_scene",
    "scene_from_dict",
    "Box",
    "Ellipsoid",
    "Glass",
    "Plane",
    "Shape",
    "Sphere",
    "TriangleMesh",
    "bumpy_blob",
    "torus_knot",
    "TraceResult",
    "trace_rays",
]
