"""fitting: optimize Loop control meshes against point clouds (and, later, silhouettes).

Built on :mod:`loopdiff`: foot points on the exact limit surface, an objective that is linear in
the control vertices for fixed foot points, and first-order (torch Adam / L-BFGS) or
second-order (optimistix Gauss–Newton / Levenberg–Marquardt) solvers.
"""

from .objective import FitWeights
from .points import FitResult, fit_points
from .projection import FootPoints, foot_points
from .scans import estimate_normals, load_points, load_registered, load_scan, voxel_downsample

__all__ = [
    "FitResult",
    "FitWeights",
    "FootPoints",
    "estimate_normals",
    "fit_points",
    "foot_points",
    "load_points",
    "load_registered",
    "load_scan",
    "voxel_downsample",
]
