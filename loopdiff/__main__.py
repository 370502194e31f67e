"""``python -m loopdiff``: the command-line interface (:mod:`loopdiff.cli`)."""

from __future__ import annotations

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
