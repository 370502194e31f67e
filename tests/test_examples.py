"""Every example runs and does what it says."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", ["quickstart.py", "nn_module.py"])
def test_example_runs(name, tmp_path):
    out = subprocess.run(
        [sys.executable, str(ROOT / "examples" / name)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    if name == "quickstart.py":
        assert (tmp_path / "out" / "examples" / "limit.ply").stat().st_size > 0
    else:
        last = float(out.stdout.strip().splitlines()[-1].split()[-1])
        assert last < 1e-3  # the model reached the target surface
