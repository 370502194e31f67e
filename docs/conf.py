"""Sphinx configuration for the loopdiff API documentation (``make docs``)."""

from __future__ import annotations

import sys
from pathlib import Path

# Document the checkout itself, also when it is not installed.
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import loopdiff  # noqa: E402

project = "loopdiff"
author = "loopdiff authors"
copyright = "loopdiff authors"
release = version = loopdiff.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
]
exclude_patterns = ["_build"]
# Docstrings use ``double backquotes`` for code throughout.
default_role = "literal"

# Google-style docstrings ("Args:", "Returns:", "Raises:", "Attributes:", "Example:").
napoleon_google_docstring = True
napoleon_numpy_docstring = False
# "Attributes:" become fields of the class; as separate attribute entries they would collide
# with the dataclass fields that autodoc documents too.
napoleon_use_ivar = True

autodoc_member_order = "bysource"
autodoc_typehints = "description"
# Types only where a parameter is documented; undocumented ones stay in the signature.
autodoc_typehints_description_target = "documented"
autodoc_default_options = {"members": True, "show-inheritance": True}

html_theme = "alabaster"
html_title = f"loopdiff {release}"
