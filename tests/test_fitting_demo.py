"""``python -m fitting.demo`` (``make demo``): the main job on the embedded synthetic scan."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("matplotlib")

from fitting.demo import main


def test_quick_demo_writes_fit_outputs_and_recovers_the_true_surface(tmp_path, capsys):
    assert main(["--out", str(tmp_path), "--quick"]) == 0
    text = capsys.readouterr().out
    assert str(tmp_path.resolve()) in text
    for name in ("scan.ply", "control.obj", "limit.ply", "metrics.json", "truth.json"):
        assert (tmp_path / "synthetic" / name).stat().st_size > 0, name
    for name in ("convergence.png", "error.png"):
        assert (tmp_path / "synthetic" / name).stat().st_size > 10_000, name
    assert (tmp_path / "surface" / "curvature.png").exists()
    truth = json.loads((tmp_path / "synthetic" / "truth.json").read_text())
    # The fit lies closer to the true surface than the noise is to it (noise RMS 1e-3).
    assert truth["rms_to_true_surface_relative"] < truth["noise_relative"]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert "bunny" not in summary  # --quick skips the real scan
