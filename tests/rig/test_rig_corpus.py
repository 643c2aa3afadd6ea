"""Pose corpora: BVH files from folders and globs, gzip, subjects, synthetic rest frames, hold-outs."""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pytest

from pipeline.core.body import load_body_model
from pipeline.core.errors import InputError
from pipeline.core.rig.bvh import read_bvh, write_bvh
from pipeline.core.rig.corpus import expand_motion_paths, leading_rest_frames, motion_name, motion_subject
from pipeline.core.rig.motion import SkeletalMotion
from pipeline.core.rig.quat import rotvec_to_unitquat
from pipeline.core.rig.smpl_from_bvh import body_skeleton

FRAMES = 60


def _walk_like(rest_frames: int, seed: int = 0) -> SkeletalMotion:
    """A smooth motion on the body's skeleton (120 fps) that starts with `rest_frames` rest poses."""
    skeleton = body_skeleton()
    rng = np.random.default_rng(seed)
    t = np.arange(FRAMES)[:, None, None] / 120.0
    amplitude = rng.uniform(0.2, 0.5, (1, skeleton.joint_count, 3))
    rotvec = amplitude * np.sin(2 * np.pi * 1.5 * t + rng.uniform(0, 6, (1, skeleton.joint_count, 3)))
    rotvec[:rest_frames] = 0.0
    quats = rotvec_to_unitquat(rotvec.reshape(-1, 3)).reshape(FRAMES, skeleton.joint_count, 4)
    root = np.tile(skeleton.rest_positions[0], (FRAMES, 1))
    return SkeletalMotion(joint_names=skeleton.joint_names, parents=skeleton.parents, rest_positions=skeleton.rest_positions,
                          local_rotations=quats, root_translation=root, fps=120.0, name="walk")  # fmt: skip


def _gzip(path: Path) -> Path:
    out = path.with_name(path.name + ".gz")
    out.write_bytes(gzip.compress(path.read_bytes()))
    path.unlink()
    return out


@pytest.fixture()
def corpus(tmp_path: Path) -> Path:
    folder = tmp_path / "corpus"
    folder.mkdir()
    write_bvh(folder / "05_01.bvh", _walk_like(1, seed=1))
    _gzip(write_bvh(folder / "07_02.bvh", _walk_like(2, seed=2)))
    _gzip(write_bvh(folder / "02_01.bvh", _walk_like(0, seed=3)))
    (folder / "notes.txt").write_text("not a motion")
    (folder / "SOURCES.tsv").write_text("file\tsubject\tcategory\n05_01.bvh\t5\twalk\n07_02.bvh.gz\t94 (inferred)\tdance\n")
    return folder


def test_expand_folders_globs_and_files(corpus):
    """Expand a folder, a glob and a file to BVH files (plain and gzip), each once, in order."""
    names = [p.name for p in expand_motion_paths([corpus])]
    assert names == ["02_01.bvh.gz", "05_01.bvh", "07_02.bvh.gz"]
    assert [p.name for p in expand_motion_paths([corpus / "*.gz", corpus / "05_01.bvh", corpus])] == ["02_01.bvh.gz", "07_02.bvh.gz", "05_01.bvh"]


@pytest.mark.parametrize("item, problem", [("missing.bvh", "not found"), ("notes.txt", "not a BVH"), ("*.fbx", "no BVH"), (".", "no BVH")])
def test_expand_refuses_what_holds_no_motion(corpus, tmp_path, item, problem):
    """Refuse a missing file, a non-BVH file and a folder or glob without motions, naming them."""
    target = tmp_path / "empty" if item == "." else corpus / item
    target.mkdir(exist_ok=True) if item == "." else None
    with pytest.raises(InputError, match=problem):
        expand_motion_paths([target])


def test_gzip_bvh_reads_like_the_plain_file(tmp_path):
    """Read a .bvh.gz exactly as the same file uncompressed."""
    plain = write_bvh(tmp_path / "m.bvh", _walk_like(0))
    copy = tmp_path / "copy.bvh"
    copy.write_bytes(plain.read_bytes())
    zipped = _gzip(copy)
    a, b = read_bvh(plain), read_bvh(zipped)
    np.testing.assert_array_equal(a.local_rotations, b.local_rotations)
    np.testing.assert_array_equal(a.root_translation, b.root_translation)
    broken = tmp_path / "broken.bvh.gz"
    broken.write_bytes(gzip.compress(plain.read_bytes())[:60])
    with pytest.raises(InputError, match="broken.bvh.gz"):
        read_bvh(broken)


def test_names_and_subjects(corpus):
    """Name a motion without its suffixes; read its subject from SOURCES.tsv, else from CMU naming."""
    assert motion_name(corpus / "07_02.bvh.gz") == "07_02"
    assert motion_subject(corpus / "05_01.bvh") == "5"
    assert motion_subject(corpus / "07_02.bvh.gz") == "94"  # the table wins over the name
    assert motion_subject(corpus / "02_01.bvh.gz") == "2"  # not in the table: CMU naming
    assert motion_subject("x/cmu_131_03.bvh") == "131"
    assert motion_subject("x/daz_salsa_01.bvh.gz") is None


@pytest.mark.parametrize("rest_frames", [0, 1, 2])
def test_leading_rest_frames_found(rest_frames):
    """Count the synthetic rest frames a motion starts with (none for a motion that starts moving)."""
    assert leading_rest_frames(_walk_like(rest_frames).local_rotations) == rest_frames


def test_pose_pool_drops_rest_frames_and_keeps_subjects(corpus):
    """Pool every corpus motion at 30 fps without its rest frames, with its subject."""
    from stages.solve.synthetic import PosePool

    model = load_body_model("default")
    paths = expand_motion_paths([corpus])
    pool = PosePool.from_bvh(paths, model, fps=30.0)
    assert pool.names == ("02_01", "05_01", "07_02")
    assert pool.subjects == ("2", "5", "94")
    # 60 frames at 120 fps less 0 / 1 / 2 rest frames, at 30 fps: 15 poses each (same duration rounding)
    kept = [(FRAMES - r - 1) / 120.0 for r in (0, 1, 2)]
    assert pool.pose_count == sum(int(np.floor(d * 30 + 1e-9)) + 1 for d in kept)
    # no rest pose among them: every pooled pose turns some joint by more than 0.1 rad
    angles = 2 * np.arccos(np.abs(pool.quats[:, 1:, 3]).clip(max=1.0))
    assert (angles.max(1) > 0.1).all()


def test_training_motions_leave_held_out_subjects_out(corpus):
    """Leave the held-out subjects' motions of a folder out of training, saying so; refuse a folder of only those."""
    from stages.solve.recipe import training_motions

    said = []
    kept = training_motions([corpus], log=said.append)
    assert [p.name for p in kept] == ["05_01.bvh", "07_02.bvh.gz"]
    assert any("02_01" in line and "subject 2" in line for line in said)
    with pytest.raises(InputError, match="held out"):
        training_motions([corpus / "02_*"], log=said.append)
