"""Training: 100 steps on synthetic data lower every loss term; seeds and checkpoints reproduce runs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stages.solve.model import LOSS_TERMS
from stages.solve.network import NetworkSpec
from stages.solve.training import TrainConfig, TrainData, Trainer


def _trainer(solve_body, generator, steps=(100,), seed=0, frames=2048):
    rng = np.random.default_rng(seed)
    data = TrainData.build(generator, frames, (), rng)
    spec = NetworkSpec(marker_count=solve_body.marker_count, width=64, blocks=1, cascade_count=len(steps))
    config = TrainConfig(stage_steps=steps, batch_size=32, taus=(0.0, 0.2), seed=seed, checkpoint_every=0)
    return Trainer.create(spec, solve_body, data, config, rng)


def test_100_steps_lower_every_loss_term(solve_body, generator):
    """Lower the mean of each term over the last 10 steps below that of the first 10."""
    trainer = _trainer(solve_body, generator)
    trainer.run()
    history = trainer.progress.history
    assert len(history) == 100
    for term in LOSS_TERMS:
        # L_DAE weighs dropped markers fully and seen ones by a tenth: compare batches with drops
        rows = [r for r in history if r["dropped"] > 0] if term == "dae" else history
        first = np.mean([r[term] for r in rows[:10]])
        last = np.mean([r[term] for r in rows[-10:]])
        assert last < first, f"{term}: {first:.5f} -> {last:.5f}"
        assert np.isfinite(last)


def test_seed_and_resume_reproduce(solve_body, generator, tmp_path):
    """Give identical weights for the same seed, also when resumed from a checkpoint."""
    a = _trainer(solve_body, generator, steps=(6, 4), frames=256)
    a.run()
    b = _trainer(solve_body, generator, steps=(6, 4), frames=256)
    b.run()
    for (k, va), vb in zip(a.model.net.state_dict().items(), b.model.net.state_dict().values()):
        assert torch.equal(va, vb), k
    # interrupted after 3 steps of stage 0, then resumed by a fresh trainer
    c = _trainer(solve_body, generator, steps=(6, 4), frames=256)
    for _ in range(3):
        c.train_step()
    ckpt = tmp_path / "run.ckpt"
    c.save_checkpoint(ckpt)
    d = _trainer(solve_body, generator, steps=(6, 4), frames=256)
    d.load_checkpoint(ckpt)
    d.run()
    for (k, va), vd in zip(a.model.net.state_dict().items(), d.model.net.state_dict().values()):
        torch.testing.assert_close(va, vd, msg=k)


def test_refuses_empty_data(solve_body, generator):
    """Refuse a run with nothing to train on."""
    with pytest.raises(ValueError, match="nothing to train"):
        _trainer(solve_body, generator, frames=0)


class _RunsCode:
    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        import os

        return (os.system, (f"touch {self.marker}",))


def test_checkpoint_that_runs_code_is_refused(solve_body, generator, tmp_path):
    """Refuse a training checkpoint holding an object that would run code, and run nothing."""
    import pickle

    trainer = _trainer(solve_body, generator, frames=64)
    path = tmp_path / "w.pt.ckpt"
    trainer.save_checkpoint(path)
    state = torch.load(path, weights_only=True)
    state["history"] = [_RunsCode(tmp_path / "ran")]
    torch.save(state, path)
    with pytest.raises(pickle.UnpicklingError):
        _trainer(solve_body, generator, frames=64).load_checkpoint(path)
    assert not (tmp_path / "ran").exists()
