"""`TorchBody`: a body model as torch tensors, posed and unposed through the Warp kernels.

This is the solve stage's entry point::

    body = TorchBody(load_body_model("default"), dtype=torch.float32)
    out = body.forward(betas, quats, trans)                  # joints (N, J, 3), vertices (N, V, 3)
    out = body.forward(betas, quats, trans, vertex_ids=ids)  # only the patch vertices
    rest_joints, rest_markers = body.unpose(quats, joints_in, markers, median_ids, trans=trans)

Everything is batch-first (N frames), metres, local joint rotations as unit quaternions xyzw
(N, J, 4) or rotation matrices (N, J, 3, 3), SMPL conventions (see `fk`). Gradients flow to
betas, rotations, translation and the unposed inputs; the model data is constant.
"""

from dataclasses import dataclass

import numpy as np
import torch

from pipeline.core.body import BodyModel

from .fk import forward_kinematics, posed_joints
from .lbs import pose_feature, pose_offsets, regressor_table, shape_blend, skin_points, skin_vertices
from .rotations import unitquat_to_rotmat
from .unpose import inverse_skin_points, unpose_correction, unpose_joints

__all__ = ["PosedBody", "TorchBody"]


@dataclass(frozen=True)
class PosedBody:
    """Output of `TorchBody.forward`.

    Attributes:
        joints: (N, J, 3) posed joints [m] (J_out).
        vertices: (N, S, 3) posed vertices [m] (T_out; S = V or len(vertex_ids)).
        transforms: (N, J, 4, 4) global joint transforms [m].
        rest_joints: (N, J, 3) rest joints of the shape [m] (J_t).
    """

    joints: torch.Tensor
    vertices: torch.Tensor
    transforms: torch.Tensor
    rest_joints: torch.Tensor


class TorchBody:
    """A `BodyModel` held as torch tensors of one dtype, with Warp-backed differentiable methods.

    Args:
        model: the SMPL-layout body.
        dtype: torch.float32 or torch.float64.
        skin_count: K influences per vertex kept (`BodyModel.skin_top_k`).
        inflate: move the template vertices this far along their rest normals [m] (the paper's
            1 cm training template); joints are regressed from the original mesh.

    Attributes (all CPU tensors):
        parents: (J,) int32.
        v_template: (V, 3) [m]; shapedirs: (V, B, 3); posedirs: (P, V, 3) or None.
        skin_indices: (V, K) int32; skin_weights: (V, K).
        joint_template: (J, 3) [m] and joint_shapedirs: (J, B, 3): J_regressor applied to the
            template and blend shapes (exact: joint regression is linear).
        regressor_indices, regressor_weights: (J, R) sparse J_regressor (`lbs.regress_joints`).
        faces: (F, 3) int64.
    """

    def __init__(self, model: BodyModel, *, dtype: torch.dtype = torch.float32, skin_count: int = 4, inflate: float = 0.0):
        self.model = model
        self.dtype = dtype
        as_t = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=dtype)  # noqa: E731
        template = model.inflated_template(inflate) if inflate else model.v_template
        self.parents = torch.as_tensor(model.parents, dtype=torch.int32)
        self.v_template = as_t(template)
        self.shapedirs = as_t(model.shapedirs.transpose(0, 2, 1))
        self.posedirs = as_t(model.posedirs.transpose(2, 0, 1)) if model.has_posedirs else None
        indices, weights = model.skin_top_k(skin_count)
        self.skin_indices = torch.as_tensor(indices, dtype=torch.int32)
        self.skin_weights = as_t(weights.astype(np.float64) / weights.astype(np.float64).sum(axis=1, keepdims=True))
        self.joint_template = as_t(model.J_regressor @ model.v_template)
        self.joint_shapedirs = as_t(np.einsum("jv,vcb->jbc", model.J_regressor, model.shapedirs))
        reg_indices, reg_weights = regressor_table(model.J_regressor)
        self.regressor_indices = reg_indices
        self.regressor_weights = reg_weights.to(dtype)
        self.faces = torch.as_tensor(model.faces, dtype=torch.int64)
        self._all_vertices = torch.arange(self.v_template.shape[0], dtype=torch.int32)

    @classmethod
    def load(cls, spec: str = "default", **kwargs) -> "TorchBody":
        """`TorchBody(load_body_model(spec), **kwargs)`."""
        from pipeline.core.body import load_body_model

        return cls(load_body_model(spec), **kwargs)

    @property
    def vertex_count(self) -> int:
        return int(self.v_template.shape[0])

    @property
    def joint_count(self) -> int:
        return int(self.parents.shape[0])

    @property
    def shape_count(self) -> int:
        return int(self.shapedirs.shape[1])

    # ------------------------------------------------------------------------------------------
    # rest pose

    def rest_joints(self, betas: torch.Tensor) -> torch.Tensor:
        """Rest joints J_t (N, J, 3) [m] of shapes betas (N, B)."""
        return shape_blend(self.joint_template, self.joint_shapedirs, betas)

    def shape(self, betas: torch.Tensor, vertex_ids: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Rest joints J_t (N, J, 3) and rest vertices T_t (N, S, 3) [m] of shapes betas (N, B)."""
        template, dirs = self.v_template, self.shapedirs
        if vertex_ids is not None:
            ids = vertex_ids.long()
            template, dirs = template[ids], dirs[ids]
        return self.rest_joints(betas), shape_blend(template, dirs, betas)

    # ------------------------------------------------------------------------------------------
    # posing

    def forward(
        self,
        betas: torch.Tensor,
        rotations: torch.Tensor,
        trans: torch.Tensor | None = None,
        vertex_ids: torch.Tensor | None = None,
    ) -> PosedBody:
        """Pose the body.

        Args:
            betas: (N, B) shape coefficients.
            rotations: (N, J, 4) local unit quaternions xyzw or (N, J, 3, 3) rotation matrices.
            trans: (N, 3) root translation [m] (None: zeros).
            vertex_ids: (S,) int32 vertices to skin (None: all).
        """
        rest_joints = self.rest_joints(betas)
        transforms = forward_kinematics(self.parents, rest_joints, rotations, trans)
        offsets = None
        if self.posedirs is not None:
            rotmats = rotations if rotations.dim() == 4 else unitquat_to_rotmat(rotations)
            offsets = pose_offsets(self.posedirs, pose_feature(rotmats), vertex_ids)
        vertices = skin_vertices(
            self.v_template,
            self.shapedirs,
            self.skin_indices,
            self.skin_weights,
            betas,
            transforms,
            rest_joints,
            vertex_ids=self._all_vertices if vertex_ids is None else vertex_ids,
            rest_offsets=offsets,
        )
        return PosedBody(joints=posed_joints(transforms), vertices=vertices, transforms=transforms, rest_joints=rest_joints)

    __call__ = forward

    def skin_weights_of(self, vertex_ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Sparse skin weights of some vertices (e.g. patch medians): (L, K) int32 ids and (L, K) weights."""
        ids = torch.as_tensor(vertex_ids).long()
        return self.skin_indices[ids], self.skin_weights[ids]

    def pose_points(self, points: torch.Tensor, vertex_ids: torch.Tensor, posed: PosedBody) -> torch.Tensor:
        """Skin rest points (N, L, 3) or (L, 3) [m] with the weights of vertices `vertex_ids` (L,)."""
        indices, weights = self.skin_weights_of(vertex_ids)
        return skin_points(indices, weights, points, posed.transforms, posed.rest_joints)

    # ------------------------------------------------------------------------------------------
    # unposing (DeepMurf Eq. 8-14)

    def unpose(
        self,
        rotations: torch.Tensor,
        joints: torch.Tensor,
        landmarks: torch.Tensor | None = None,
        landmark_vertex_ids: torch.Tensor | None = None,
        *,
        trans: torch.Tensor | None = None,
        mode: str = "exact",
        correct: bool | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Unpose joints and landmarks with the predicted rotations.

        Args:
            rotations: (N, J, 4) or (N, J, 3, 3) local rotations.
            joints: (N, J, 3) posed joints [m] (J_in).
            landmarks: (N, L, 3) posed landmarks [m] (markers L'), or None.
            landmark_vertex_ids: (L,) median vertex of each landmark's patch: its skin weights
                unpose the landmark, its template position is the Eq. 14 reference point.
            trans: (N, 3) root translation [m] (None: the rest root is the posed root). With
                root-centred inputs, `joints[:, 0] - self.rest_joints(betas)[:, 0]` puts the
                unposed skeleton on the shape's own rest root.
            mode: "exact" or "blend" (see `unpose`).
            correct: add the Eq. 14 correction from the mean-shape template (default: only for
                "blend", where it matters; for "exact" it is zero up to rounding).
        Returns:
            Rest joints (N, J, 3) [m] and rest landmarks (N, L, 3) [m] (None without landmarks).
        """
        rest_joints, inverse = unpose_joints(self.parents, rotations, joints, trans)
        if landmarks is None:
            return rest_joints, None
        indices, weights = self.skin_weights_of(landmark_vertex_ids)
        rest = inverse_skin_points(indices, weights, inverse, landmarks, mode)
        if correct if correct is not None else mode == "blend":
            rest = rest + self.unpose_correction(rotations, landmark_vertex_ids, mode)
        return rest_joints, rest

    def unpose_correction(self, rotations: torch.Tensor, vertex_ids: torch.Tensor, mode: str = "blend") -> torch.Tensor:
        """Eq. 14 offsets (N, L, 3) [m] for landmarks at `vertex_ids` (L,), reference = mean-shape template."""
        indices, weights = self.skin_weights_of(vertex_ids)
        points = self.v_template[torch.as_tensor(vertex_ids).long()]
        return unpose_correction(self.parents, rotations, self.joint_template, points, indices, weights, mode)
