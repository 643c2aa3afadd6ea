"""Weights files: round trip, float16 storage, clear errors for wrong files and bodies."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from pipeline.errors import InputError
from stages.solve.weights import load_solver, save_weights


def test_round_trip(small_model, body_model, tmp_path):
    """Load the saved network with the same outputs (float16 weights) and its metadata."""
    model = small_model(cascade_count=2)
    model.eval()
    path = save_weights(tmp_path / "w.pt", model, train={"steps": [1, 2]})
    loaded, info = load_solver(path, body_model)
    assert info.spec == model.spec and info.labels == model.body.layout.labels and info.train["steps"] == [1, 2]
    x = model.body.template_markers[None]
    v = torch.ones(1, model.body.marker_count, dtype=torch.bool)
    with torch.no_grad():
        a, b = model.predict(x, v), loaded.predict(x, v)
    torch.testing.assert_close(a.posed.joints, b.posed.joints, atol=5e-3, rtol=0)
    assert path.stat().st_size < 2_000_000


def test_bad_files_and_other_bodies(small_model, body_model, tmp_path):
    """Refuse missing files, non-weights files and weights trained on another body."""
    with pytest.raises(InputError, match="not found"):
        load_solver(tmp_path / "none.pt", body_model)
    junk = tmp_path / "junk.pt"
    junk.write_text("not torch")
    with pytest.raises(InputError, match="not a solver weights file"):
        load_solver(junk, body_model)
    path = save_weights(tmp_path / "w.pt", small_model(cascade_count=1))
    other = dataclasses.replace(body_model, v_template=body_model.v_template * 1.01, name="bigger")
    with pytest.raises(InputError, match="trained on body model"):
        load_solver(path, other)
