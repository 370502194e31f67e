"""fitting: optimize Loop control meshes against point clouds and silhouettes.

Built on :mod:`loopdiff`.  Point-cloud fitting (``fit_points``) and silhouette fitting
(``fit_silhouettes``) are separate work items and not part of this release yet.
"""

__all__: list[str] = []
