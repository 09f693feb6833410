"""torchrecon.eval"""

from torchrecon.eval.mesh import MeshErrors, mesh_errors, surface_distance

__all__ = ["MeshErrors", "mesh_errors", "surface_distance"]
