"""loopdiff: exact, differentiable Loop subdivision limit surfaces for PyTorch.

Evaluates the limit surface of Loop subdivision exactly at any ``(face, u, v)`` as a linear map
of the control vertices (J. Stam, *Evaluation of Loop Subdivision Surfaces*, 1998), with
derivatives, normals and curvature, and gradients to the vertices and to the parameters.

>>> import loopdiff
>>> surf = loopdiff.LoopSurface(faces)                     # doctest: +SKIP
>>> pts = surf(vertices, face, uv)                         # doctest: +SKIP
"""

from .creases import SharpnessTags, tag_creases
from .eigen import Eigenstructure, eigenstructure
from .errors import ParameterError, TopologyError, UnsupportedTopologyError
from .io import load_mesh, save_mesh, to_trimesh
from .module import LimitEvaluation, LoopSurface
from .repair import RepairedMesh, RepairReport, repair_mesh
from .sparse import SparseMatrix
from .subdivision import subdivide, subdivide_tagged
from .topology import MeshTopology

__version__ = "0.1.0"

__all__ = [
    "Eigenstructure",
    "LimitEvaluation",
    "LoopSurface",
    "MeshTopology",
    "ParameterError",
    "RepairReport",
    "RepairedMesh",
    "SharpnessTags",
    "SparseMatrix",
    "TopologyError",
    "UnsupportedTopologyError",
    "__version__",
    "eigenstructure",
    "load_mesh",
    "repair_mesh",
    "save_mesh",
    "subdivide",
    "subdivide_tagged",
    "tag_creases",
    "to_trimesh",
]
