"""BVH reading and writing: real CMU files, unusual layouts, units, axes and malformed files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.core.rig.bvh import UNIT_SCALES, read_bvh, write_bvh
from pipeline.core.rig.quat import euler_to_unitquat, unitquat_angle
from testdata import shared_file as shared



def motion_numbers(path: Path) -> np.ndarray:
    lines = path.read_text().splitlines()
    start = next(k for k, line in enumerate(lines) if line.strip() == "MOTION") + 3
    return np.array([[float(v) for v in line.split()] for line in lines[start:] if line.strip()])


# Odd but valid: CRLF, per-joint channel orders, a translating non-root joint with 2 position
# channels, a 1-channel joint, a joint name with a space, braces on the joint line, End Sites.
ODD_BVH = (
    "HIERARCHY\r\n"
    "ROOT Hips\r\n{\r\n"
    "  OFFSET 0 90 0\r\n"
    "  CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation\r\n"
    "  JOINT Spine {\r\n"
    "    OFFSET 0 10 1\r\n"
    "    CHANNELS 5 Xrotation Zrotation Yrotation Xposition Yposition\r\n"
    "    JOINT Left Arm\r\n    {\r\n"
    "      OFFSET 20 5 0\r\n"
    "      CHANNELS 1 Zrotation\r\n"
    "      End Site\r\n      {\r\n        OFFSET 25 0 0\r\n      }\r\n"
    "    }\r\n"
    "  }\r\n"
    "  JOINT Leg\r\n  {\r\n"
    "    OFFSET 10 -5 0\r\n"
    "    CHANNELS 3 zrotation yrotation xrotation\r\n"
    "    End Site\r\n    {\r\n      OFFSET 0 -80 0\r\n    }\r\n"
    "  }\r\n"
    "}\r\n"
    "MOTION\r\n"
    "Frames: 2\r\n"
    "Frame Time: 0.04\r\n"
    "1.5 90 -2 10 20 30 5 -5 40 0.5 10.25 -30 1 2 3\r\n"
    "1.75 91 -2.5 -170 80 170 0 0 0 0 10 95.5 0 0 0\r\n"
)


def test_cmu_round_trip_is_exact(tmp_path):
    """Read -> write -> read a CMU file: same skeleton, same numbers at the file's precision."""
    source = shared("bvh/cmu_131_01.bvh")
    first = read_bvh(source)
    out = write_bvh(tmp_path / "out.bvh", first)
    second = read_bvh(out)
    assert second.joint_names == first.joint_names
    assert np.array_equal(second.parents, first.parents)
    assert np.array_equal(second.rest_positions, first.rest_positions)
    assert np.array_equal(second.root_translation, first.root_translation)
    assert second.bvh_layout == first.bvh_layout
    assert np.max(unitquat_angle(second.local_rotations, first.local_rotations)) < 1e-12
    assert np.array_equal(motion_numbers(out), motion_numbers(source))


def test_cmu_units_and_frame_are_detected():
    """Detect CMU's 1/0.45-inch units and give a standing subject in metres, Y-up, at 120 fps."""
    motion = read_bvh(shared("bvh/cmu_131_01.bvh"))
    assert motion.bvh_layout.unit_scale == pytest.approx(UNIT_SCALES["cmu"])
    assert motion.bvh_layout.up_axis == "y" and motion.bvh_layout.decimals == 4
    assert motion.joint_count == 31 and motion.frame_count == 994
    assert motion.fps == pytest.approx(120.0, rel=1e-4)
    positions = motion.world_positions()
    assert 0.8 < positions[:, 0, 1].mean() < 1.1  # hips height [m]
    assert positions[..., 1].min() > -0.05  # nothing far below the floor
    head = motion.joint_names.index("Head")
    assert positions[:, head, 1].mean() > positions[:, 0, 1].mean() + 0.3


def test_odd_layout_reads_into_metres_and_round_trips(tmp_path):
    """Read per-joint orders, partial position channels and End Sites; write back the same numbers."""
    path = tmp_path / "odd.bvh"
    path.write_bytes(ODD_BVH.encode())
    motion = read_bvh(path, scale="cm")
    assert motion.joint_names == ("Hips", "Spine", "Left Arm", "Leg")
    assert np.array_equal(motion.parents, [-1, 0, 1, 0])
    assert motion.fps == pytest.approx(25.0)
    assert np.allclose(motion.rest_positions[2], [0.2, 1.05, 0.01])
    assert np.allclose(motion.end_offsets[2], [0.25, 0.0, 0.0]) and np.isnan(motion.end_offsets[0]).all()
    # Root rotation: Yrotation Xrotation Zrotation = R_y R_x R_z.
    expected = euler_to_unitquat(np.deg2rad([[10.0, 20.0, 30.0]]), "YXZ")
    assert unitquat_angle(motion.local_rotations[0, 0], expected[0]) < 1e-12
    # Spine translates: X, Y from its channels, Z from its OFFSET.
    assert np.allclose(motion.joint_offsets[0, 1], [0.005, 0.1025, 0.01])
    assert np.allclose(motion.root_translation[1], [0.0175, 0.91, -0.025])
    out = write_bvh(tmp_path / "odd_out.bvh", motion)
    again = read_bvh(out, scale="cm")
    assert np.max(unitquat_angle(again.local_rotations, motion.local_rotations)) < 1e-9
    assert np.allclose(again.joint_offsets, motion.joint_offsets)
    assert np.allclose(motion_numbers(out), motion_numbers(path), atol=1e-12)


def test_scale_and_up_axis_options(tmp_path):
    """Take a numeric scale and convert a Z-up file to Y-up."""
    zup = ODD_BVH.replace("OFFSET 0 90 0", "OFFSET 0 0 90").replace("OFFSET 0 10 1", "OFFSET 0 1 10")
    zup = zup.replace("OFFSET 10 -5 0", "OFFSET 10 0 -5").replace("OFFSET 0 -80 0", "OFFSET 0 0 -80")
    path = tmp_path / "zup.bvh"
    path.write_text(zup)
    motion = read_bvh(path, scale=0.01, up="auto")
    assert motion.bvh_layout.up_axis == "z"
    assert np.allclose(motion.rest_positions[0], [0.0, 0.9, 0.0])
    assert np.allclose(motion.rest_positions[1], [0.0, 1.0, -0.01])


@pytest.mark.parametrize(
    "text, problem",
    [
        ("", "empty file"),
        ("ROOT Hips\n{\n}\n", "line 1: not a BVH file"),
        ("HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\nCHANNELS 3 Xrotation Wrotation Zrotation\n}\nMOTION\nFrames: 0\nFrame Time: 0.1\n", "line 5: unknown channel 'Wrotation'"),
        ("HIERARCHY\nROOT Hips\n{\nOFFSET 0 zero 0\n}\nMOTION\nFrames: 0\nFrame Time: 0.1\n", "line 4: OFFSET of 'Hips': 'zero' is not a number"),
        ("HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\nCHANNELS 1 Xrotation\n}\n", "line 6: no MOTION section"),
        ("HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\nCHANNELS 1 Xrotation\nMOTION\nFrames: 1\nFrame Time: 0.1\n1\n", "closing joint 'Hips'"),
        ("HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\nCHANNELS 2 Xrotation Yrotation\n}\nMOTION\nFrames: 1\nFrame Time: 0.1\n1 2 3\n", "line 10: frame 0 has 3 values"),
        ("HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\nCHANNELS 1 Xrotation\n}\nMOTION\nFrames: 3\nFrame Time: 0.1\n1\n2\n", "2 frame lines but 'Frames: 3'"),
        ("HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\nCHANNELS 1 Xrotation\n}\nMOTION\nFrames: 1\nFrame Time: 0\n1\n", "line 9: expected 'Frame Time: <seconds>'"),
        ("HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\nCHANNELS 1 Xrotation\n}\nMOTION\nFrames: 1\nFrame Time: 0.1\nabc\n", "line 10: 'abc' is not a number"),
        ("HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\nJOINT Hips\n{\nOFFSET 0 1 0\n}\n}\nMOTION\nFrames: 0\nFrame Time: 0.1\n", "line 5: duplicate joint name 'Hips'"),
    ],
)
def test_malformed_files_name_the_file_and_line(tmp_path, text, problem):
    """Raise one InputError naming the file, the line and the problem."""
    path = tmp_path / "bad.bvh"
    path.write_text(text)
    with pytest.raises(InputError) as err:
        read_bvh(path)
    message = str(err.value)
    assert message.startswith(str(path)) and problem in message and "\n" not in message


def test_missing_file_and_bad_scale(tmp_path):
    """Refuse a missing file and an unknown unit."""
    with pytest.raises(InputError, match="not found"):
        read_bvh(tmp_path / "nope.bvh")
    path = tmp_path / "odd.bvh"
    path.write_text(ODD_BVH)
    with pytest.raises(InputError, match="unknown unit 'furlong'"):
        read_bvh(path, scale="furlong")


def test_write_bvh_of_a_non_depth_first_skeleton(tmp_path):
    """Write SMPL's joint order (not depth first) and read back the same world joints by name."""
    from pipeline.core.body import SMPL_JOINT_NAMES, SMPL_PARENTS, load_body_model
    from pipeline.core.rig.motion import SkeletalMotion

    rng = np.random.default_rng(3)
    quats = rng.normal(size=(6, 24, 4))
    quats /= np.linalg.norm(quats, axis=-1, keepdims=True)
    motion = SkeletalMotion(
        joint_names=SMPL_JOINT_NAMES,
        parents=np.asarray(SMPL_PARENTS),
        rest_positions=load_body_model("default").rest_joints(),
        local_rotations=quats,
        root_translation=rng.normal(size=(6, 3)),
        fps=30.0,
    )
    again = read_bvh(write_bvh(tmp_path / "smpl.bvh", motion), scale=0.01)  # written in cm
    order = [again.joint_names.index(n) for n in SMPL_JOINT_NAMES]
    assert order != list(range(24))  # the file really is in another order
    np.testing.assert_allclose(again.world_positions()[:, order], motion.world_positions(), atol=2e-5)
