"""opac2_jax.report.render on bad input (the GIF itself is rendered in test_smoke.py, from the smoke run)."""

from __future__ import annotations

from opac2_jax.report import render


def test_render_refuses_a_non_run(tmp_path, capsys):
    assert render.main([str(tmp_path)]) == 2
    assert "not a run directory" in capsys.readouterr().err
