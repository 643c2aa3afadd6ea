"""Weights files: round trip, float16 storage, clear errors for wrong files and bodies."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from pipeline.core.errors import InputError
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
    assert loaded.mirror is None  # not trained on mirrored poses: no mirror averaging
    symmetric, _ = load_solver(save_weights(tmp_path / "m.pt", model, train={"augment_poses": True}), body_model)
    assert symmetric.mirror is not None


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


def test_a_set_network_loads_on_superset_patches(body_model, tmp_path):
    """A network of one shipped set reads superset names on superset patches; load it back so."""
    import numpy as np

    from stages.solve.body import SolveBody
    from stages.solve.network import NetworkSpec
    from stages.solve.recipe import network_layout
    from stages.solve.weights import build_model

    body = SolveBody(body_model, network_layout("mosh"))
    model = build_model(NetworkSpec(marker_count=body.marker_count, width=32, blocks=1, cascade_count=1), body)
    loaded, info = load_solver(save_weights(tmp_path / "mosh.pt", model), body_model)
    assert info.layout == "mosh" and loaded.body.layout.labels == body.layout.labels
    assert all(np.array_equal(a, b) for a, b in zip(loaded.body.layout.patches, body.layout.patches))


def test_default_weights_follow_the_takes_markers():
    """"default" solves a take of the mosh vocabulary with the shipped mosh model when it has most
    of one of its layouts' labels, every other take with the superset model."""
    from pipeline.core.markers.vocabulary import SET_LABELS
    from stages.solve.layouts import EVAL_LABELS_MOSH67
    from stages.solve.weights import (
        DEDICATED_WEIGHTS_PATHS,
        DEFAULT_WEIGHTS_PATH,
        shipped_weights_for,
    )

    mosh = DEDICATED_WEIGHTS_PATHS["mosh"]
    if not mosh.exists():
        pytest.fail(f"the shipped mosh solver weights are missing: {mosh}")
    assert shipped_weights_for("mosh", SET_LABELS["mosh"]) == mosh
    assert shipped_weights_for("mosh", EVAL_LABELS_MOSH67) == mosh
    assert shipped_weights_for("mosh", EVAL_LABELS_MOSH67[:37]) == mosh  # like the qualisys sample
    assert shipped_weights_for("mosh", EVAL_LABELS_MOSH67[:30]) == DEFAULT_WEIGHTS_PATH  # under half
    assert shipped_weights_for("cmu41", SET_LABELS["cmu41"]) == DEFAULT_WEIGHTS_PATH
    assert shipped_weights_for("pig39", SET_LABELS["pig39"]) == DEFAULT_WEIGHTS_PATH
