"""Exceptions raised by loopdiff.

Every error names the offending element (which face, which edge, which vertex, which value) so
that a user can find it in their own data.  All of them are ``ValueError`` subclasses, so code
that already catches ``ValueError`` keeps working.
"""

from __future__ import annotations

__all__ = ["ParameterError", "TopologyError", "UnsupportedTopologyError"]


class TopologyError(ValueError):
    """The control mesh is not a valid input (bad indices, non-manifold, mis-oriented, ...)."""


class UnsupportedTopologyError(TopologyError):
    """The control mesh is valid but uses a feature this version does not evaluate."""


class ParameterError(ValueError):
    """Evaluation inputs are invalid: shapes, dtypes, face ids or (u, v) outside the triangle."""
