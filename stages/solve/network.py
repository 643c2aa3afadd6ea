"""DeepMurf's network (paper Sec. 3.1-3.2, Fig. 2): DAE -> ATN -> cascade Psi_0..Psi_c.

All parts are fully connected networks with ReLU, dropout (keep 0.8) and skip connections, Xavier
initialised. Inputs are markers in the canonical frame (`procrustes.normalise_frames`), zero where
missing, with their validity mask:

1. DAE: (markers, mask) -> recovered markers `L_hat`, as offsets from the template's markers (the
   canonical frame is the template's, so the template is the natural first guess for a missing
   marker); `L' = M * L + (1 - M) * L_hat`.
2. ATN: (L', mask) -> logits A (J, M); `J_in = softmax_rows(A) @ L'` (Eq. 2). Joints and markers are
   then expressed relative to the root joint `J_in[0]`, which is also where the body's root goes.
3. Psi_0: (J_in, L', mask) -> raw quaternions (J, 4) and betas (B,); Psi_i (i > 0) also reads the
   previous output and adds a residual to it. Quaternions are normalised, w >= 0.

The validity mask is an input of every part (the paper feeds zeros only): with one model over the
89-label superset, a label a take does not have and a marker the take lost look the same as zeros
otherwise. Without attention (Table 1's ablation) Psi_0 reads L' alone (relative to the markers' mean), there
is no J_in, and Psi also regresses the root position relative to that mean (3 more outputs); with
`root_offset` it regresses an offset from J_in[0] the same way.
Psi_0 adds the identity quaternion to its output, so a zero output is the rest pose; the output
layers of Psi_1.. start at zero, so each residual stage starts exactly where the previous one is.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from torch import nn

from warp_kernels.rotations import canonical_unitquat

__all__ = ["MLP", "DeepMurfNet", "NetOutput", "NetworkSpec"]


@dataclass(frozen=True, kw_only=True)
class NetworkSpec:
    """Architecture of a DeepMurf network (stored with the weights).

    Attributes:
        marker_count: M, markers of the layout the network reads (89 for the superset).
        joint_count: J = 24.
        shape_count: B = 10.
        width: hidden units of every layer.
        blocks: residual blocks (two layers each) per network.
        dropout: drop probability (the paper keeps 0.8, i.e. drops 0.2).
        cascade_count: number of Psi networks (1 = Psi_0 only; the paper's best has 2).
        use_dae: run the denoising autoencoder (else missing markers stay zero).
        use_attention: ATN + J_in (else Psi reads the markers alone).
        procrustes: rotate frames to the template before solving.
        procrustes_weighting: "uniform" (every observed marker counts the same, the paper's) or
            "pelvis" (pelvis markers 1, trunk 0.3, limbs 0.02: the canonical frame is the pelvis's).
        output_gain: scale of Psi_0's final-layer Xavier weights (1 = the paper's plain Xavier).
        root_offset: the cascade also regresses an offset of the body's root from J_in[0] (so the
            later, incremental stages can still correct the translation once the ATN is frozen).
    """

    marker_count: int
    joint_count: int = 24
    shape_count: int = 10
    width: int = 512
    blocks: int = 2
    dropout: float = 0.2
    cascade_count: int = 2
    use_dae: bool = True
    use_attention: bool = True
    procrustes: bool = True
    procrustes_weighting: str = "uniform"
    output_gain: float = 1.0
    root_offset: bool = False

    def to_dict(self) -> dict:
        return asdict(self)


class MLP(nn.Module):
    """Linear -> ReLU, `blocks` residual blocks of two Linear-ReLU-Dropout layers, Linear."""

    def __init__(self, in_features: int, out_features: int, width: int, blocks: int, dropout: float, out_gain: float = 1.0):
        super().__init__()
        self.inp = nn.Linear(in_features, width)
        self.blocks = nn.ModuleList(
            nn.Sequential(
                nn.Linear(width, width), nn.ReLU(), nn.Dropout(dropout),
                nn.Linear(width, width), nn.ReLU(), nn.Dropout(dropout),
            )
            for _ in range(blocks)
        )  # fmt: skip
        self.out = nn.Linear(width, out_features)
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.xavier_uniform_(module.weight)
                nn.init.zeros_(module.bias)
        with torch.no_grad():
            self.out.weight.mul_(out_gain)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = torch.relu(self.inp(x))
        for block in self.blocks:
            if self.training:
                h = h + block(h)
            else:  # the same without the (identity) dropout calls: matters at batch 1
                h = h + torch.relu(block[3](torch.relu(block[0](h))))
        return self.out(h)


@dataclass
class NetOutput:
    """What the network computes for a batch of N frames (canonical frame, metres).

    Attributes:
        recovered: (N, M, 3) DAE output L_hat (the input markers when there is no DAE).
        merged: (N, M, 3) L' = M * L + (1 - M) * L_hat.
        joints_in: (N, J, 3) ATN joints J_in (None without attention).
        attention: (N, J, M) softmax weights (None without attention).
        root: (N, 3) where the body's root joint goes (J_in[0], or regressed without attention).
        quats: per cascade stage, (N, J, 4) unit quaternions xyzw (local joint rotations).
        betas: per cascade stage, (N, B) shape coefficients.
    """

    recovered: torch.Tensor
    merged: torch.Tensor
    joints_in: torch.Tensor | None
    attention: torch.Tensor | None
    root: torch.Tensor
    quats: list[torch.Tensor] = field(default_factory=list)
    betas: list[torch.Tensor] = field(default_factory=list)


class DeepMurfNet(nn.Module):
    """DAE + ATN + cascade (see the module docstring)."""

    def __init__(self, spec: NetworkSpec):
        super().__init__()
        self.spec = spec
        M, J, B, W = spec.marker_count, spec.joint_count, spec.shape_count, spec.width
        args = {"width": W, "blocks": spec.blocks, "dropout": spec.dropout}
        # DAE and ATN start neutral (zero output layer): recovered markers = the template's, and
        # uniform attention (J_in = the markers' mean); Psi_0 starts with Xavier outputs.
        self.dae = MLP(M * 4, M * 3, out_gain=0.0, **args) if spec.use_dae else None
        self.atn = MLP(M * 4, J * M, out_gain=0.0, **args) if spec.use_attention else None
        joint_in = J * 3 if spec.use_attention else 0
        self._root_outputs = 3 if (not spec.use_attention or spec.root_offset) else 0
        out = J * 4 + B + self._root_outputs
        # Residual stages start as the identity (zero output layer): Psi_i begins where Psi_{i-1} is.
        self.cascade = nn.ModuleList(
            MLP(joint_in + M * 4 + (out if i else 0), out, out_gain=spec.output_gain if i == 0 else 0.0, **args)
            for i in range(spec.cascade_count)
        )
        identity = torch.zeros(J, 4)
        identity[:, 3] = 1.0
        self.register_buffer("identity", identity.reshape(-1), persistent=False)
        # The template's markers in the canonical frame (set by the owner, e.g. DeepMurf).
        self.register_buffer("marker_prior", torch.zeros(M, 3), persistent=False)

    def forward(self, markers: torch.Tensor, valid: torch.Tensor, *, cascades: int | None = None) -> NetOutput:
        """Run the network on canonical markers (N, M, 3) with validity (N, M).

        `cascades` limits how many Psi stages run (default: all).
        """
        N, M = valid.shape
        J, B = self.spec.joint_count, self.spec.shape_count
        mask = valid.to(markers.dtype)
        x = markers * mask.unsqueeze(-1)
        if self.dae is not None:
            recovered = self.marker_prior + self.dae(torch.cat([x.reshape(N, -1), mask], -1)).reshape(N, M, 3)
            merged = mask.unsqueeze(-1) * x + (1 - mask.unsqueeze(-1)) * recovered
        else:
            recovered = merged = x
        joints_in = attention = None
        if self.atn is not None:
            logits = self.atn(torch.cat([merged.reshape(N, -1), mask], -1)).reshape(N, J, M)
            attention = torch.softmax(logits, dim=-1)
            joints_in = attention @ merged
            root = joints_in[:, :1]
            features = [(joints_in - root).reshape(N, -1), (merged - root).reshape(N, -1), mask]
        else:
            root = (merged * mask.unsqueeze(-1)).sum(1, keepdim=True) / mask.sum(1).clamp_min(1)[:, None, None]
            features = [(merged - root).reshape(N, -1), mask]
        out = NetOutput(recovered=recovered, merged=merged, joints_in=joints_in, attention=attention, root=root[:, 0])
        stages = len(self.cascade) if cascades is None else min(cascades, len(self.cascade))
        raw = None
        for i in range(stages):
            inputs = features if raw is None else features + [raw]
            delta = self.cascade[i](torch.cat(inputs, -1))
            if raw is None:
                raw = delta + torch.cat([self.identity, delta.new_zeros(delta.shape[1] - J * 4)])
            else:
                raw = raw + delta
            out.quats.append(canonical_unitquat(raw[:, : J * 4].reshape(N, J, 4)))
            out.betas.append(raw[:, J * 4 : J * 4 + B])
        if self._root_outputs and raw is not None:
            out.root = root[:, 0] + raw[:, J * 4 + B :]
        return out

    def freeze_below(self, stage: int) -> None:
        """Train only Psi_`stage` (DAE, ATN and earlier Psi frozen) - the incremental cascade."""
        for p in self.parameters():
            p.requires_grad_(False)
        for p in self.cascade[stage].parameters():
            p.requires_grad_(True)
        if stage == 0:
            for p in self.parameters():
                p.requires_grad_(True)
