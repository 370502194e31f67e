"""The API reference (docs/, built by ``make docs``) lists every public name of loopdiff."""

from __future__ import annotations

import re
from pathlib import Path

import loopdiff

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_every_public_name_of_loopdiff_is_documented():
    text = (DOCS / "api" / "loopdiff.rst").read_text()
    documented = set(re.findall(r"^\.\. auto\w+:: (?:loopdiff\.)?(\w+)\s*$", text, re.M))
    missing = sorted(set(loopdiff.__all__) - documented - {"__version__"})
    assert not missing, f"add these to docs/api/loopdiff.rst: {missing}"


def test_docs_pages_are_in_the_toctree():
    index = (DOCS / "index.rst").read_text()
    pages = {p.relative_to(DOCS).with_suffix("").as_posix() for p in DOCS.rglob("*.rst")}
    assert {p for p in pages if p != "index" and p not in index} == set()
