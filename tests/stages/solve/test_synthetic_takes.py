"""The synthetic protocol as takes: one body and fixed marker spots per take, solved by the default
solve and scored against the truth (self-contained: the demo walk written as a BVH)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.core.config import load_config
from pipeline.core.rig.bvh import write_bvh
from pipeline.core.rig.motion import SkeletalMotion
from pipeline.core.rig.smpl_from_bvh import body_skeleton
from stages.solve.layouts import EVAL_LABELS_MOSH67
from stages.solve.synthetic_takes import score_take, synthetic_take


@pytest.fixture(scope="module")
def walk_bvh(tmp_path_factory, body_model):
    """The demo walk (1.5 s at 60 fps) as a BVH of the body's own skeleton."""
    from pipeline.app.demo import make_demo

    demo = make_demo(fps=60.0, seconds=1.5, model=body_model)
    skeleton = body_skeleton(body_model)
    motion = SkeletalMotion(joint_names=skeleton.joint_names, parents=skeleton.parents, rest_positions=skeleton.rest_positions,
                            local_rotations=demo.local_rotations, root_translation=demo.translation + skeleton.rest_positions[0],
                            fps=60.0, name="walk")  # fmt: skip
    return write_bvh(tmp_path_factory.mktemp("bvh") / "walk.bvh", motion)


@pytest.fixture(scope="module")
def mosh_model():
    from stages.solve.weights import load_weights_cached, weights_for

    config = load_config()
    return load_weights_cached(weights_for(config.solve.weights, "mosh", EVAL_LABELS_MOSH67), config.body.model)[0]


def _generator(model):
    from stages.solve.limits import joint_limits
    from stages.solve.synthetic import SyntheticGenerator

    return SyntheticGenerator(model.body, joint_limits(model.body.model))


def test_a_take_keeps_every_marker_on_one_spot_off_the_skin(mosh_model):
    """A take's markers ride fixed spots: a body holding one pose gives the same markers in every
    frame (single-frame sampling does not), each 8-10 mm off the true skin."""
    from stages.solve.attachments import _closest_on_triangles

    generator = _generator(mosh_model)
    rng = np.random.default_rng(0)
    pose = generator.sample_poses(1, rng)
    rotmats = np.repeat(pose, 5, axis=0)
    trans = np.zeros((5, 3))
    betas = rng.normal(0.0, 1.0, mosh_model.body.shape_count)
    take = generator.take(rotmats, trans, betas, rng)
    assert torch.allclose(take.markers[0], take.markers[4])
    frames = generator.sample(2, rng)
    assert not torch.allclose(frames.markers[0][frames.valid[0]], frames.markers[1][frames.valid[0]])
    skin = generator.vertices(take.subset(slice(0, 1)))[0].numpy().astype(np.float64)
    faces = mosh_model.body.model.faces
    a, b, c = skin[faces[:, 0]], skin[faces[:, 1]], skin[faces[:, 2]]
    off = []
    for point in take.markers[0].numpy().astype(np.float64):
        bary, d2 = _closest_on_triangles(point, a, b, c)
        off.append(np.sqrt(d2.min()))
    off = np.array(off) * 1000.0
    assert np.median(off) == pytest.approx(9.0, abs=1.0) and off.max() < 10.5


def test_the_default_solve_of_a_synthetic_take_is_scored_against_the_truth(walk_bvh, mosh_model):
    """The demo walk worn by a random body, 30 % of the samples dropped: the default solve puts the
    body within a few centimetres of the truth and the dropped markers near where they were; a
    take whose truth is another body scores far worse (the score measures the body, not the fit)."""
    generator = _generator(mosh_model)
    rng = np.random.default_rng(1)
    markers, truth = synthetic_take(generator, walk_bvh, EVAL_LABELS_MOSH67, "mosh", rng, fps=60.0, frames=90)
    assert markers.positions.shape == (90, len(EVAL_LABELS_MOSH67), 3) and markers.valid.all()
    config = load_config()
    score = score_take(markers, truth, generator, config, tau=0.3, refine_steps=0, rng=np.random.default_rng(2))
    assert score.frames == 90 and score.tau == 0.3
    assert score.t_out < 25.0 and score.j_out < 20.0
    assert score.recovered is not None and score.recovered < 15.0
    # the same markers scored against a truth 5 cm to the side: the body error reads ~50 mm
    shifted = truth.subset(slice(None))
    shifted.trans = shifted.trans + torch.tensor([0.05, 0.0, 0.0])
    shifted.joints = shifted.joints + torch.tensor([0.05, 0.0, 0.0])
    wrong = score_take(markers, shifted, generator, config, tau=0.3, refine_steps=0, rng=np.random.default_rng(2))
    assert wrong.t_out > 40.0 and wrong.j_out > 40.0
