"""Mirror averaging: the reflection of markers, joints, rotations and shapes, and an averaged
network that answers the mirror image of a frame with the mirror image of its answer."""

from __future__ import annotations

import numpy as np
import torch

from stages.solve.mirror import Mirror, average_outputs


def test_mirror_of_the_default_body(solve_body, limits, generator):
    """Partners are involutions; the default shape space is symmetric (beta matrix = identity);
    quaternion reflection is the rotation matrices' S R S with swapped joints; mirrored markers
    of a synthetic body are the markers of the mirrored body."""
    from pipeline.core.rig.quat import rotmat_to_unitquat, unitquat_to_rotmat
    from stages.solve.synthetic import mirrored_poses

    mirror = Mirror.of(solve_body)
    for swap in (mirror.marker_swap, mirror.joint_swap):
        assert torch.equal(swap[swap], torch.arange(len(swap))) and not torch.equal(swap, torch.arange(len(swap)))
    np.testing.assert_allclose(mirror.beta_matrix.numpy(), np.eye(solve_body.shape_count), atol=1e-3)
    names = list(solve_body.model.joint_names)
    assert names[int(mirror.joint_swap[names.index("left_wrist")])] == "right_wrist"
    labels = list(solve_body.layout.labels)
    assert labels[int(mirror.marker_swap[labels.index("LASI")])] == "RASI"
    assert labels[int(mirror.marker_swap[labels.index("C7")])] == "C7"

    from stages.solve.limits import sample_limited_rotmats

    R = sample_limited_rotmats(limits, 6, np.random.default_rng(0))
    q = torch.as_tensor(rotmat_to_unitquat(R), dtype=torch.float32)
    np.testing.assert_allclose(unitquat_to_rotmat(mirror.quats(q).double().numpy()), mirrored_poses(R, names), atol=1e-5)
    torch.testing.assert_close(mirror.quats(mirror.quats(q)), q)


def test_averaged_network_is_mirror_equivariant(small_model, generator):
    """With mirror averaging, the answer for a mirrored frame is the mirrored answer (exactly, up to
    float rounding): every output (markers, joints, rotations, shape, root); averaging an output
    with itself changes nothing; without averaging a fresh network is not equivariant."""
    model = small_model()
    model.eval()
    batch = generator.sample(8, np.random.default_rng(2), set_name="mosh67")
    canonical, _, _ = model.canonicalise(batch.markers, batch.valid)
    mirror = Mirror.of(model.body)
    mirrored_in, mirrored_valid = mirror.markers(canonical), mirror.markers(batch.valid)

    def gap(a, b):
        return max(
            float((a.root - b.root).abs().max()),
            float((a.joints_in - b.joints_in).abs().max()),
            float((a.recovered - b.recovered).abs().max()),
            float((a.betas[-1] - b.betas[-1]).abs().max()),
            float(torch.minimum((a.quats[-1] - b.quats[-1]).abs(), (a.quats[-1] + b.quats[-1]).abs()).max()),
        )

    with torch.no_grad():
        plain = model.network_output(canonical, batch.valid)
        plain_mirrored = mirror.output(model.network_output(mirrored_in, mirrored_valid))
        assert gap(plain, plain_mirrored) > 1e-3
        assert gap(average_outputs(plain, plain), plain) < 1e-6
        model.use_mirror_average()
        out = model.network_output(canonical, batch.valid)
        out_mirrored = mirror.output(model.network_output(mirrored_in, mirrored_valid))
        assert gap(out, out_mirrored) < 3e-5  # float32 rounding (outputs ~1); unaveraged > 1e-3
        torch.testing.assert_close(out.quats[-1].norm(dim=-1), torch.ones(8, model.body.joint_count))
        prediction = model.predict(batch.markers, batch.valid)
        assert torch.isfinite(prediction.posed.joints).all()
