"""Unsupervised training (paper Sec. 3.3 and 4.1): incremental cascade, synthetic and real takes.

The cascade is trained incrementally: DAE + ATN + Psi_0 end-to-end with L_1 (Eq. 15) for
`stage_steps[0]` steps, then everything frozen and Psi_1 trained with L_2 (Eq. 16), and so on.
Adam with the paper's learning rate 1e-3, decayed along a cosine to `final_lr_ratio` of it within
each stage (the paper trains at a constant rate; the decay settles the last steps on 2 CPU cores).

A batch mixes real takes (marker data only; a random heading and position are applied) and a fixed
pool of `synthetic_count` synthetic frames (`synthetic.SyntheticGenerator`), `real_share` of it
real when takes are given. Each batch drops markers at a rate drawn from `taus` (Table 2's
training with missing markers). Nothing but marker positions and validity reaches the losses.

Determinism: one numpy Generator and torch's RNG are seeded from `seed`; checkpoints store both
states, the step, the stage and the optimiser, so `resume` continues the identical run.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .body import SolveBody
from .data import MappedTake
from .model import LOSS_TERMS, DeepMurf, LossWeights
from .network import NetworkSpec
from .synthetic import SyntheticGenerator
from .weights import build_model

__all__ = ["TrainConfig", "TrainData", "TrainProgress", "Trainer"]


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """The training recipe.

    Attributes:
        stage_steps: optimisation steps of each cascade stage (len = the network's cascade count).
        batch_size: frames per step (the paper's 256).
        learning_rate: Adam's step size at the start of each stage.
        final_lr_ratio: cosine decay to this fraction of `learning_rate` at the end of a stage.
        taus: drop rates; each batch uses one of them at random.
        real_share: share of each batch drawn from real takes (when there are any).
        seed: seeds numpy and torch.
        threads: torch CPU threads.
        checkpoint_every: steps between checkpoints (0 = only at the end of each stage).
        weights: loss weights and options.
        use_unpose, use_joints: ablation switches (Table 1).
    """

    stage_steps: tuple[int, ...] = (3000, 1500)
    batch_size: int = 256
    learning_rate: float = 1e-3
    final_lr_ratio: float = 0.05
    taus: tuple[float, ...] = (0.0, 0.1, 0.3)
    real_share: float = 0.5
    seed: int = 0
    threads: int = 1
    checkpoint_every: int = 200
    weights: LossWeights = field(default_factory=LossWeights)
    use_unpose: bool = True
    use_joints: bool = True

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["stage_steps"] = list(self.stage_steps)
        d["taus"] = list(self.taus)
        return d


@dataclass
class TrainData:
    """What a run trains on.

    Attributes:
        synthetic_markers: (S, M, 3) float32 and synthetic_valid (S, M) bool, or None.
        takes: real takes in the network's columns.
    """

    synthetic_markers: torch.Tensor | None = None
    synthetic_valid: torch.Tensor | None = None
    takes: Sequence[MappedTake] = ()

    @classmethod
    def build(cls, generator: SyntheticGenerator | None, synthetic_count: int, takes: Sequence[MappedTake], rng: np.random.Generator, chunk: int = 1024) -> TrainData:
        markers = valid = None
        if generator is not None and synthetic_count > 0:
            parts = [generator.sample(min(chunk, synthetic_count - s), rng) for s in range(0, synthetic_count, chunk)]
            markers = torch.cat([p.markers for p in parts])
            valid = torch.cat([p.valid for p in parts])
        return cls(markers, valid, tuple(takes))

    @property
    def synthetic_count(self) -> int:
        return 0 if self.synthetic_markers is None else int(self.synthetic_markers.shape[0])

    @property
    def real_frames(self) -> int:
        return sum(t.frame_count for t in self.takes)

    def describe(self) -> dict[str, Any]:
        return {"synthetic": self.synthetic_count, "takes": {t.name: t.frame_count for t in self.takes}}


@dataclass
class TrainProgress:
    """Where a run is: stage, step in the stage, and the loss history (one row per step)."""

    stage: int = 0
    step: int = 0
    history: list[dict[str, float]] = field(default_factory=list)


def _heading_rotations(count: int, rng: np.random.Generator) -> torch.Tensor:
    angle = rng.uniform(-np.pi, np.pi, count)
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros((count, 3, 3))
    R[:, 0, 0], R[:, 0, 2], R[:, 1, 1], R[:, 2, 0], R[:, 2, 2] = c, s, 1.0, -s, c
    return torch.as_tensor(R, dtype=torch.float32)


class Trainer:
    """Trains a DeepMurf model (see the module docstring)."""

    def __init__(self, model: DeepMurf, data: TrainData, config: TrainConfig, rng: np.random.Generator):
        if len(config.stage_steps) != model.spec.cascade_count:
            raise ValueError(f"{len(config.stage_steps)} stage step counts for {model.spec.cascade_count} cascade stages")
        if data.synthetic_count == 0 and not data.takes:
            raise ValueError("nothing to train on: give takes or synthetic frames")
        self.model = model
        self.data = data
        self.config = config
        self.rng = rng
        self.progress = TrainProgress()
        self.optimizer: torch.optim.Optimizer | None = None
        self._take_frames = np.array([t.frame_count for t in data.takes], dtype=np.int64)
        if data.takes:
            self._real_positions = torch.as_tensor(np.concatenate([t.positions for t in data.takes]))
            self._real_valid = torch.as_tensor(np.concatenate([t.valid for t in data.takes]))

    @classmethod
    def create(cls, spec: NetworkSpec, body: SolveBody, data: TrainData, config: TrainConfig, rng: np.random.Generator) -> Trainer:
        torch.manual_seed(config.seed)
        return cls(build_model(spec, body), data, config, rng)

    # -- batches -------------------------------------------------------------------------------

    def batch(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(markers (N, M, 3), valid (N, M), valid_in (N, M)) for one step."""
        cfg, rng = self.config, self.rng
        N = cfg.batch_size
        n_real = 0
        if self.data.takes:
            n_real = N if self.data.synthetic_count == 0 else round(cfg.real_share * N)
        parts_m, parts_v = [], []
        if n_real:
            idx = torch.as_tensor(rng.integers(0, self._real_positions.shape[0], n_real))
            pos, val = self._real_positions[idx], self._real_valid[idx]
            centre = (pos * val.unsqueeze(-1)).sum(1) / val.sum(1, keepdim=True).clamp_min(1)
            R = _heading_rotations(n_real, rng)
            shift = torch.as_tensor(rng.uniform(-1.0, 1.0, (n_real, 3)) * [1.0, 0.1, 1.0], dtype=torch.float32)
            pos = torch.einsum("nij,nmj->nmi", R, pos - centre.unsqueeze(1)) + (centre + shift).unsqueeze(1)
            parts_m.append(pos * val.unsqueeze(-1))
            parts_v.append(val)
        if N - n_real:
            idx = torch.as_tensor(rng.integers(0, self.data.synthetic_count, N - n_real))
            parts_m.append(self.data.synthetic_markers[idx])
            parts_v.append(self.data.synthetic_valid[idx])
        markers, valid = torch.cat(parts_m), torch.cat(parts_v)
        tau = float(rng.choice(cfg.taus))
        valid_in = valid & torch.as_tensor(rng.random(valid.shape) >= tau)
        return markers, valid, valid_in

    # -- optimisation --------------------------------------------------------------------------

    def _start_stage(self, stage: int) -> None:
        self.model.net.freeze_below(stage)
        params = [p for p in self.model.net.parameters() if p.requires_grad]
        self.optimizer = torch.optim.Adam(params, lr=self.config.learning_rate)

    def _set_modes(self, stage: int) -> None:
        """Dropout only in the parts being trained."""
        net = self.model.net
        net.train(stage == 0)
        for i, psi in enumerate(net.cascade):
            psi.train(i == stage)

    def _lr(self, stage: int, step: int) -> float:
        total = max(1, self.config.stage_steps[stage])
        ratio = self.config.final_lr_ratio
        return self.config.learning_rate * (ratio + (1 - ratio) * 0.5 * (1 + math.cos(math.pi * min(step, total) / total)))

    def train_step(self) -> dict[str, float]:
        stage = self.progress.stage
        if self.optimizer is None:
            self._start_stage(stage)
        self._set_modes(stage)
        for group in self.optimizer.param_groups:
            group["lr"] = self._lr(stage, self.progress.step)
        markers, valid, valid_in = self.batch()
        total, terms = self.model.objective(
            markers, valid, valid_in, self.config.weights, stage=stage,
            use_unpose=self.config.use_unpose, use_joints=self.config.use_joints,
        )  # fmt: skip
        self.optimizer.zero_grad(set_to_none=True)
        if not torch.isfinite(total):
            raise FloatingPointError(f"loss is {float(total)} at stage {stage} step {self.progress.step}")
        total.backward()
        self.optimizer.step()
        row = {k: float(v) for k, v in terms.items()}
        row["total"] = float(total.detach())
        row["stage"] = stage
        # share of the observed markers dropped from the input (L_DAE's dropped part is 0 without)
        row["dropped"] = float((valid & ~valid_in).sum() / valid.sum().clamp_min(1))
        self.progress.history.append(row)
        self.progress.step += 1
        return row

    def run(self, *, checkpoint: Path | None = None, on_step: Callable[[dict[str, float], Trainer], None] | None = None) -> TrainProgress:
        """Train every remaining stage; checkpoint to `checkpoint` every `checkpoint_every` steps."""
        torch.set_num_threads(self.config.threads)
        steps = self.config.stage_steps
        while self.progress.stage < len(steps):
            while self.progress.step < steps[self.progress.stage]:
                row = self.train_step()
                if on_step is not None:
                    on_step(row, self)
                every = self.config.checkpoint_every
                if checkpoint is not None and every and self.progress.step % every == 0:
                    self.save_checkpoint(checkpoint)
            self.progress.stage += 1
            self.progress.step = 0
            self.optimizer = None
            if checkpoint is not None:
                self.save_checkpoint(checkpoint)
        self.model.eval()
        return self.progress

    # -- checkpoints ---------------------------------------------------------------------------

    def save_checkpoint(self, path: Path) -> None:
        from pipeline.core.atomic import atomic_path

        state = {
            "net": self.model.net.state_dict(),
            "optimizer": None if self.optimizer is None else self.optimizer.state_dict(),
            "stage": self.progress.stage,
            "step": self.progress.step,
            "history": self.progress.history,
            "numpy_rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "config": self.config.to_dict(),
            "spec": self.model.spec.to_dict(),
        }
        with atomic_path(path) as tmp:
            torch.save(state, tmp)

    def load_checkpoint(self, path: Path) -> None:
        # tensors, numbers, strings and containers only: a checkpoint file never runs code
        state = torch.load(path, map_location="cpu", weights_only=True)
        if state["spec"] != self.model.spec.to_dict():
            raise ValueError(f"{path}: checkpoint of another network ({state['spec']})")
        self.model.net.load_state_dict(state["net"])
        self.progress = TrainProgress(stage=state["stage"], step=state["step"], history=list(state["history"]))
        self.rng.bit_generator.state = state["numpy_rng"]
        torch.set_rng_state(state["torch_rng"])
        self.optimizer = None
        if state["optimizer"] is not None and self.progress.stage < len(self.config.stage_steps):
            self._start_stage(self.progress.stage)
            self.optimizer.load_state_dict(state["optimizer"])

    def summary(self, last: int = 50) -> dict[str, float]:
        """Mean loss terms over the last `last` steps of the final stage."""
        rows = self.progress.history[-last:]
        return {k: float(np.mean([r[k] for r in rows])) for k in (*LOSS_TERMS, "total")} if rows else {}
