"""The Anny rig's retarget layer in Blender (the reference DCC): bones, action, deformed mesh."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.core.rig.anny_rig import load_anny_rig
from pipeline.core.body.model import SMPLH_JOINT_NAMES, SMPLH_PARENTS
from pipeline.core.rig.mapping import map_joints
from pipeline.core.rig.motion import Skeleton, SkeletalMotion
from pipeline.core.rig.quat import unitquat_rotate
from pipeline.core.rig.transfer import transfer_motion
from usd_out.retarget import write_rig_usd

DCC = Path(__file__).resolve().parents[2] / "dcc"


def _blender_env():
    path = DCC / "blender_env.py"
    if not path.is_file():
        pytest.skip("needs tests/dcc/blender_env.py (the Blender harness)")
    spec = importlib.util.spec_from_file_location("blender_env", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_anny_retarget_imports_in_blender_with_bones_action_and_skinning(tmp_path):
    """Import retarget_anny.usdc in Blender: 104 bones, an action over the take, the mesh deformed
    as ours, the fingers included (the source is SMPL-H's 52 joints on Anny's skeleton)."""
    blender = _blender_env()
    rig = load_anny_rig()
    mapping = map_joints(rig.skeleton.joint_names, rig.skeleton.parents)
    smplh = Skeleton(joint_names=SMPLH_JOINT_NAMES, parents=np.asarray(SMPLH_PARENTS),
                     rest_positions=rig.skeleton.rest_positions[[mapping.joints[n] for n in SMPLH_JOINT_NAMES]])
    rng = np.random.default_rng(0)
    local = Rotation.from_rotvec(rng.normal(scale=0.3, size=(20 * 52, 3))).as_quat().reshape(20, 52, 4)
    root = smplh.rest_positions[0] + np.linspace(0.0, 0.5, 20)[:, None] * [0.0, 0.0, 1.0]
    motion = transfer_motion(SkeletalMotion.from_skeleton(smplh, local, root, 30.0), rig.skeleton)
    finger = rig.skeleton.joint_names.index("finger2-2.L")
    assert np.ptp(Rotation.from_quat(motion.local_rotations[:, finger]).magnitude()) > 0.2  # the fingers are driven
    layer = write_rig_usd(tmp_path / "retarget_anny.usdc", rig, motion, start_time_code=1)
    report = blender.run_blender_script(DCC / "blender_import.py", str(layer), "--frames", "1,15", "--npy-dir", str(tmp_path / "npy"))
    (armature,) = report["armatures"]
    assert armature["bones"] == 104 and armature["action"] is not None
    assert armature["action_frame_range"] == [1.0, 20.0]
    (mesh,) = report["meshes"]
    assert mesh["vertices"] == rig.mesh.vertex_count and "ARMATURE" in mesh["modifiers"] and mesh["vertex_groups"] == 104
    rotations, positions = motion.world()
    rest = rig.skeleton.rest_positions
    for frame in (1, 15):
        f = frame - 1
        ours = sum(
            rig.mesh.joint_weights[:, k:k + 1]
            * (unitquat_rotate(rotations[f, rig.mesh.joint_indices[:, k]], rig.mesh.points - rest[rig.mesh.joint_indices[:, k]])
               + positions[f, rig.mesh.joint_indices[:, k]])
            for k in range(rig.mesh.influence_count)
        )
        theirs = np.load(report["evaluated"][mesh["name"]][str(frame)])
        # Blender is Z-up: ours (x, y, z) -> (x, -z, y).
        assert np.abs(theirs - np.stack((ours[:, 0], -ours[:, 2], ours[:, 1]), axis=1)).max() < 1e-4
