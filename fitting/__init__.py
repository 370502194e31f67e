"""fitting: optimize Loop control meshes against point clouds and multi-view silhouettes.

Built on :mod:`loopdiff`: foot points on the exact limit surface, an objective that is linear in
the control vertices for fixed foot points, and first-order (torch Adam / L-BFGS) or
second-order (optimistix Gauss–Newton / Levenberg–Marquardt) solvers.
"""

from .cameras import (
    camera_ring,
    camera_sphere,
    load_cameras,
    look_at,
    pinhole_cameras,
    project,
    save_cameras,
)
from .objective import FitWeights
from .points import FitResult, fit_points
from .projection import FootPoints, foot_points
from .raster import SoftSilhouetteRenderer, hard_silhouettes, iou, soft_silhouettes
from .scans import (
    estimate_normals,
    load_points,
    load_registered,
    load_scan,
    sample_mesh_surface,
    voxel_downsample,
)
from .silhouettes import SilhouetteResult, SilhouetteWeights, fit_silhouettes, load_masks
from .synthetic import SyntheticScan, synthetic_scan

__all__ = [
    "FitResult",
    "FitWeights",
    "FootPoints",
    "SilhouetteResult",
    "SilhouetteWeights",
    "SoftSilhouetteRenderer",
    "SyntheticScan",
    "camera_ring",
    "camera_sphere",
    "estimate_normals",
    "fit_points",
    "fit_silhouettes",
    "foot_points",
    "hard_silhouettes",
    "iou",
    "load_cameras",
    "load_masks",
    "load_points",
    "load_registered",
    "load_scan",
    "look_at",
    "pinhole_cameras",
    "project",
    "sample_mesh_surface",
    "save_cameras",
    "soft_silhouettes",
    "synthetic_scan",
    "voxel_downsample",
]
