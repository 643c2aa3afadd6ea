"""The DeepMurf model: canonicalisation, network, body model and the training objective together.

`DeepMurf.predict` maps observed markers to the network output and the posed body in the canonical
frame; `DeepMurf.objective` returns every loss term of Eq. 15 (cascade stage 0: L_1, with L_DAE)
or Eq. 16 (later stages: L_2) for one batch. Weights default to the paper's
lambda_1..6 = 1, 0.1, 1, 0.1, 10, 2.

Training targets: the network sees `valid_in` (the observed markers after any extra random drops),
the losses that fit the body (L_T, L_unpose's marker term) use every *observed* marker
(`valid`), the DAE's L1 the observed markers too (denoising: the dropped ones must be recovered),
the dropped ones weighted in full and the ones it saw by `DAE_SEEN_WEIGHT`: only a missing
marker's recovered position reaches the network (a seen one passes through as observed), and a
mean over every observed marker gave the dropped ones a tenth of the term (27.7 / 32.9 / 45.2 mm
error on them at tau 0.1 / 0.3 / 0.5 with the old mean, the paper's 6.8-8.1).
Everything is marker data: no pose, shape or joint ground truth enters the objective.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from .body import UNPOSE_MODES, PosedBody, SolveBody
from .losses import ASSIGNMENTS, beta_loss, dae_loss, joint_loss, phi_loss, surface_loss
from .network import DeepMurfNet, NetOutput, NetworkSpec
from .procrustes import normalise_frames

__all__ = ["DAE_SEEN_WEIGHT", "LOSS_TERMS", "OBSERVED_WEIGHT", "DeepMurf", "LossWeights", "Prediction"]

LOSS_TERMS = ("dae", "beta", "phi", "joints", "surface", "unpose")
DAE_SEEN_WEIGHT = 0.1
"""Weight of the markers the DAE saw in L_DAE, beside 1 for those dropped from its input."""


@dataclass(frozen=True, kw_only=True)
class LossWeights:
    """Balancing terms lambda_1..6 of Eq. 15-16 and loss options.

    Attributes:
        dae, beta, phi, joints, surface, unpose: lambda_1..lambda_6.
        assignment: L_T's patch assignment ("nearest", "per_axis" = Eq. 6 literally, "hard").
        unpose_mode: "blend" (Eq. 13) or "exact" (inverse of the blended forward transform).
        unpose_correction: add Eq. 14's correction offset to blended unposed markers.
    """

    dae: float = 1.0
    beta: float = 0.1
    phi: float = 1.0
    joints: float = 0.1
    surface: float = 10.0
    unpose: float = 2.0
    assignment: str = "nearest"
    unpose_mode: str = "blend"
    unpose_correction: bool = True

    def __post_init__(self) -> None:
        if self.assignment not in ASSIGNMENTS:
            raise ValueError(f"assignment {self.assignment!r}; known: {', '.join(ASSIGNMENTS)}")
        if self.unpose_mode not in UNPOSE_MODES:
            raise ValueError(f"unpose_mode {self.unpose_mode!r}; known: {', '.join(UNPOSE_MODES)}")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Prediction:
    """Network output plus the posed body of one cascade stage, canonical frame.

    Attributes:
        net: the raw network output (all stages that ran).
        posed: PosedBody of the stage used.
        quats: (N, J, 4) local rotations of that stage; betas: (N, B).
        rotation: (N, 3, 3) and offset (N, 3): canonical -> world is `R^T x + offset`.
        canonical: (N, M, 3) the network's input markers.
    """

    net: NetOutput
    posed: PosedBody
    quats: torch.Tensor
    betas: torch.Tensor
    rotation: torch.Tensor
    offset: torch.Tensor
    canonical: torch.Tensor


OBSERVED_WEIGHT = 0.5
"""Skinning weight a marker needs on a joint's subtree for the joint to count as observed."""


def _marker_subtree_weights(body: SolveBody) -> torch.Tensor:
    """(M, J) each marker's skinning weight (its patch's median vertex) on every joint's subtree."""
    M, J = body.marker_count, body.joint_count
    own = torch.zeros(M, J)
    own.scatter_add_(1, body.marker_skin_indices.long(), body.marker_skin_weights.float())
    subtree = own.clone()
    for j in reversed(range(1, J)):  # parents come before their children
        subtree[:, body.parents[j]] += subtree[:, j]
    return subtree


class DeepMurf(nn.Module):
    """Network + body + joint-limit bounds."""

    def __init__(self, spec: NetworkSpec, body: SolveBody, quat_lower: torch.Tensor, quat_upper: torch.Tensor):
        super().__init__()
        if spec.marker_count != body.marker_count:
            raise ValueError(f"network reads {spec.marker_count} markers, the layout has {body.marker_count}")
        self.spec = spec
        self.net = DeepMurfNet(spec)
        self.net.marker_prior.copy_(body.template_markers)
        self.body = body
        self.register_buffer("quat_lower", torch.as_tensor(quat_lower, dtype=torch.float32), persistent=False)
        self.register_buffer("quat_upper", torch.as_tensor(quat_upper, dtype=torch.float32), persistent=False)
        self.register_buffer("marker_subtree_weights", _marker_subtree_weights(body), persistent=False)
        self.mirror = None  # a `mirror.Mirror` when `predict` averages each frame with its mirror image

    def use_mirror_average(self, on: bool = True) -> None:
        """Average the network's answer for each frame with its answer for the mirrored frame
        (`mirror`: for weights trained on mirrored poses). ValueError for an asymmetric body."""
        from .mirror import Mirror

        self.mirror = Mirror.of(self.body) if on else None

    def observed_joints(self, valid: torch.Tensor) -> torch.Tensor:
        """(N, J) bool: joints whose rotation the frame's valid markers (N, M) can show.

        A joint's rotation moves its own vertices and every descendant's; it is observed when at
        least one valid marker sits mostly (`OBSERVED_WEIGHT` of its skinning) on them. The others
        (in every shipped layout the fingers and the toes, the SMPL layout's "hand" and "foot"
        joints) cannot be solved from markers: they keep the rest rotation instead of whatever
        the network learned to output for an unseen joint (on held-out synthetic frames this
        takes the refined mean vertex error from 12.3 to 9.5 mm; the fingers alone are 20 % of
        the mesh's vertices).
        """
        weights = self.marker_subtree_weights >= OBSERVED_WEIGHT  # (M, J)
        return (valid.unsqueeze(-1) & weights.unsqueeze(0)).any(1)

    def reset_unobserved(self, out: NetOutput, valid: torch.Tensor) -> None:
        """Set the rotations of unobserved joints (`observed_joints`) to identity, every stage."""
        observed = self.observed_joints(valid).unsqueeze(-1)
        identity = torch.zeros(4, dtype=out.quats[0].dtype)
        identity[3] = 1.0
        out.quats[:] = [torch.where(observed, q, identity) for q in out.quats]

    # -- inference ---------------------------------------------------------------------------

    def canonicalise(self, markers: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(canonical markers, rotation, offset) - see `procrustes.normalise_frames`."""
        weights = self.body.pelvis_weights if self.spec.procrustes_weighting == "pelvis" else None
        return normalise_frames(markers, valid, self.body.template_markers, rotate=self.spec.procrustes, marker_weights=weights)

    def pose_output(self, out: NetOutput, stage: int = -1) -> PosedBody:
        """The body of cascade `stage`, with its root joint at the network's root, canonical frame."""
        from warp_kernels.rotations import unitquat_to_rotmat

        quats, betas = out.quats[stage], out.betas[stage]
        rest_root = self.body.rest_joints(betas)[:, 0]
        return self.body.pose(unitquat_to_rotmat(quats), betas, out.root - rest_root)

    def network_output(self, canonical: torch.Tensor, valid: torch.Tensor, *, cascades: int | None = None) -> NetOutput:
        """The network on canonical markers (N, M, 3), averaged with its mirrored answer when on."""
        out = self.net(canonical, valid, cascades=cascades)
        if self.mirror is not None:
            from .mirror import average_outputs

            mirrored = self.net(self.mirror.markers(canonical), self.mirror.markers(valid), cascades=cascades)
            out = average_outputs(out, self.mirror.output(mirrored))
        return out

    def predict(self, markers: torch.Tensor, valid: torch.Tensor, *, cascades: int | None = None) -> Prediction:
        """Markers (N, M, 3) [m] in any frame, validity (N, M) -> Prediction (canonical frame)."""
        canonical, rotation, offset = self.canonicalise(markers, valid)
        out = self.network_output(canonical, valid, cascades=cascades)
        self.reset_unobserved(out, valid)
        posed = self.pose_output(out)
        return Prediction(net=out, posed=posed, quats=out.quats[-1], betas=out.betas[-1], rotation=rotation, offset=offset, canonical=canonical)

    # -- training ----------------------------------------------------------------------------

    def objective(
        self,
        markers: torch.Tensor,
        valid: torch.Tensor,
        valid_in: torch.Tensor,
        weights: LossWeights,
        *,
        stage: int,
        use_unpose: bool = True,
        use_joints: bool = True,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Total loss and its terms for a batch.

        Args:
            markers: (N, M, 3) observed markers [m] (any value where not `valid`).
            valid: (N, M) observed markers.
            valid_in: (N, M) the markers the network may see (a subset of `valid`).
            stage: cascade stage being trained (0: Eq. 15 incl. L_DAE; > 0: Eq. 16).
            use_unpose, use_joints: ablation switches (Table 1).
        Returns:
            total (scalar) and a dict of the unweighted terms (scalars, detached).
        """
        body = self.body
        canonical_in, rotation, offset = self.canonicalise(markers, valid_in)
        target = torch.einsum("nij,nmj->nmi", rotation, markers - offset.unsqueeze(1)) * valid.unsqueeze(-1)
        out = self.net(canonical_in, valid_in, cascades=stage + 1)
        posed = self.pose_output(out, stage)
        quats, betas = out.quats[stage], out.betas[stage]
        zero = markers.new_zeros(())
        terms: dict[str, torch.Tensor] = {}
        if stage == 0 and self.net.dae is not None:
            dropped = valid & ~valid_in
            terms["dae"] = dae_loss(target, out.recovered, dropped) + DAE_SEEN_WEIGHT * dae_loss(target, out.recovered, valid_in)
        else:
            terms["dae"] = zero
        terms["beta"] = beta_loss(betas)
        terms["phi"] = phi_loss(quats, self.quat_lower, self.quat_upper)
        T_out = body.patch_vertices(betas, posed)
        terms["surface"] = surface_loss(target, valid, T_out, body.patches, assignment=weights.assignment, median_index=body.median_index)
        if out.joints_in is not None and use_joints:
            terms["joints"] = joint_loss(out.joints_in, posed.joints)
        else:
            terms["joints"] = zero
        if out.joints_in is not None and use_unpose:
            shift = (out.joints_in[:, 0] - posed.rest_joints[:, 0]).unsqueeze(1)
            joints_t, inverse = body.unpose_joints(posed, out.joints_in)
            markers_t = body.unpose_markers(posed, inverse, target, mode=weights.unpose_mode, correct=weights.unpose_correction)
            rest_vertices = body.patch_rest_vertices(betas) + shift
            terms["unpose"] = joint_loss(joints_t, posed.rest_joints + shift) + surface_loss(
                markers_t, valid, rest_vertices, body.patches, assignment=weights.assignment, median_index=body.median_index
            )
        else:
            terms["unpose"] = zero
        total = (
            weights.dae * terms["dae"] + weights.beta * terms["beta"] + weights.phi * terms["phi"]
            + weights.joints * terms["joints"] + weights.surface * terms["surface"] + weights.unpose * terms["unpose"]
        )  # fmt: skip
        return total, {k: v.detach() for k, v in terms.items()}
