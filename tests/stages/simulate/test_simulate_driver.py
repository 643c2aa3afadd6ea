"""The cloth driver on the body: dropping, real motion, blow-up detection, the layer and the stage."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from stages.simulate import (
    ClothSimulation,
    SimulationError,
    motion_from_bvh,
    procedural_motion,
    simulate_garment,
)
from stages.simulate.motion import BodySkinner
from usd_out.garment import read_garment_points, write_garment_layer


def test_garment_dropped_on_a_static_body_ends_outside_it(small_tshirt, body_model, fast_config):
    """Drop the T-shirt from 4 cm above the rest body: it lands on the shoulders, outside the body."""
    lifted = dataclasses.replace(small_tshirt, vertices=small_tshirt.vertices + [0.0, 0.04, 0.0])
    config = dataclasses.replace(fast_config, settle_time=0.8)
    animation = simulate_garment(lifted, body_model, procedural_motion("still", duration=0.2), config)
    m = animation.metrics
    assert m["penetration_share_peak"] == 0.0
    assert m["penetration_max"][-1] < config.penetration_depth
    final = animation.points[-1]
    drop = small_tshirt.vertices[:, 1].mean() - final[:, 1].mean()
    assert -0.005 < drop < 0.05  # resting on the shoulders, not fallen through or floating
    assert m["strain_mean_overall"] < 0.05


def test_short_real_motion_has_no_nan_and_little_penetration(small_tshirt, body_model, fast_config, shared_path):
    """Simulate 1 s of a real CMU motion: finite, below 0.5 % of the vertices in the body at the
    end of the pre-roll and at every sample after it."""
    motion = motion_from_bvh(shared_path("bvh/cmu_131_01.bvh"), body_model, seconds=1.0)
    animation = simulate_garment(small_tshirt, body_model, motion, fast_config)
    m = animation.metrics
    assert animation.frame_count == 31
    assert np.isfinite(animation.points).all()
    # measured 0-0.57 % over pre-roll lengths (settle 0.4-0.5 s, blend 0.3-0.4 s): a vertex or
    # four of the hem caught in the lifted thigh at the first frame, 17-35 mm deep
    assert m["after_preroll_penetration_share"] <= 0.005
    assert m["penetration_share_peak_samples"] <= 0.005  # the simulation at its own samples
    # inside the skin at the body's 120 Hz frames, the garment interpolated between its 30 fps
    # samples (what a DCC shows): measured 0.57 % of vertices at the worst frame
    assert m["penetration_share_peak"] <= 0.01
    assert m["strain_mean_overall"] < 0.08
    # the garment follows the body: it stays around the torso
    skinner = BodySkinner(body_model, motion.betas, 0.0)
    rot, trans = motion.sample(1.0)
    body = skinner.pose(rot, trans)
    assert np.linalg.norm(animation.points[-1].mean(0) - body.mean(0)) < 0.4


def test_contact_strain_limit_relieves_the_armpit_pinch(small_tshirt, body_model, fast_config, shared_path):
    """The post-collision strain limits (contact_strain_sweeps sliding along the body, then
    crush_limit_sweeps) lower the strain peak of cloth held and pressed between arm and torso,
    which the plain solve tears, keep every edge within the compression limit and the cloth out
    of the body."""
    from stages.simulate.mesh import unique_edges

    motion = motion_from_bvh(shared_path("bvh/cmu_131_01.bvh"), body_model, seconds=1.0)
    plain_config = dataclasses.replace(fast_config, contact_strain_sweeps=0, crush_limit_sweeps=0, max_compression=0.0)
    plain = simulate_garment(small_tshirt, body_model, motion, plain_config)
    limited = simulate_garment(small_tshirt, body_model, motion, fast_config)
    assert np.isfinite(limited.points).all()
    edges = unique_edges(small_tshirt.faces)
    v = small_tshirt.vertices
    rest = np.linalg.norm(v[edges[:, 0]] - v[edges[:, 1]], axis=-1)

    def strain(animation):  # (F, E)
        x = animation.points
        return np.linalg.norm(x[:, edges[:, 0]] - x[:, edges[:, 1]], axis=-1) / rest - 1

    assert strain(plain).max() > 1.0 and strain(plain).min() < -fast_config.max_compression - 0.1  # torn and crushed
    assert strain(limited).max() < 0.95 * strain(plain).max()
    assert strain(limited).min() >= -fast_config.max_compression - 0.01
    assert limited.metrics["penetration_share_peak_samples"] <= 0.005


def test_nan_and_blow_up_stop_with_a_clear_error(small_tshirt, body_model, fast_config):
    """Report NaN positions and a torn cloth as SimulationError naming where."""
    skinner = BodySkinner(body_model, np.zeros(10), fast_config.body_inflation)
    sim = ClothSimulation(small_tshirt, skinner, fast_config)
    sim.check("start")
    x = small_tshirt.vertices.copy()
    x[::3] *= 3.0  # a third of the vertices flung out: most edges torn
    sim.set_positions(x)
    with pytest.raises(SimulationError, match="blew up at frame 7"):
        sim.check("frame 7")
    x[5] = np.nan
    sim.set_positions(x)
    with pytest.raises(SimulationError, match="NaN"):
        sim.check("frame 8")


def test_garment_layer_is_valid_usd_with_time_samples(tmp_path, small_tshirt, body_model, fast_config):
    """Write a short animation: valid layer, Y-up metres, rate = output fps, one sample per frame."""
    from pxr import Usd, UsdGeom

    config = dataclasses.replace(fast_config, settle_time=0.1, blend_time=0.0)
    animation = simulate_garment(small_tshirt, body_model, procedural_motion("arms", duration=0.2), config)
    path = write_garment_layer(tmp_path / "garment.usdc", animation, config)
    from usd_out.validate import validate_layer

    assert validate_layer(path) == []
    stage = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetTimeCodesPerSecond() == config.output_fps
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0.0, animation.frame_count - 1)
    assert stage.GetDefaultPrim().GetName() == "Take"
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Take/Garment"))
    assert mesh.GetNormalsAttr().GetNumTimeSamples() == animation.frame_count
    material = mesh.GetPrim().GetCustomDataByKey("garment")["material"]
    assert material["areal_density"] == pytest.approx(0.18)
    points, faces, fps = read_garment_points(path)
    assert points.shape == animation.points.shape and fps == config.output_fps
    np.testing.assert_allclose(points, animation.points, atol=1e-6)
    np.testing.assert_array_equal(faces, small_tshirt.faces)


def test_stage_run_reads_the_body_layer_and_writes_garment_and_metrics(tmp_path, body_model, write_body_layer):
    """Run the stage on a take folder with a body layer: garment.usdc and metrics.json appear."""
    from pipeline.core.config import Config
    from pipeline.core.take import Take
    from stages.simulate import run

    motion = procedural_motion("walk", duration=0.3, fps=30.0)
    take = Take.from_directory(tmp_path / "take")
    take.directory.mkdir()
    write_body_layer(take.layer("body"), body_model, motion.rotations, motion.translation, fps=30.0)
    config = Config().replace("simulate", garment_vertices=400, settle_time=0.2, blend_time=0.2, output_fps=20.0,
                              garment_cache=str(tmp_path / "garments"))
    [path] = run(take, config)
    assert path == take.layer("garment") and path.is_file()
    metrics = json.loads(take.metrics_path.read_text())["simulate"]
    assert metrics["frame_count"] == 7  # 0.3 s at 20 fps, both ends
    assert len(metrics["penetration_share"]) == 7
    assert len(metrics["strain_mean"]) == 7 and len(metrics["strain_max"]) == 7  # per frame, as the report plots
    assert metrics["strain_mean_overall"] == pytest.approx(np.mean(metrics["strain_mean"]))
    assert metrics["garment"] == "tshirt"
    from pipeline.app.report.data import load_take_data

    cloth = load_take_data(take.directory).cloth
    assert {"penetration_share", "strain_mean", "strain_max"} <= set(cloth.series)
    points, _, fps = read_garment_points(path)
    assert fps == 20.0 and points.shape[0] == 7
    assert len(list((tmp_path / "garments").glob("tshirt-400-*.npz"))) == 1  # the built garment is kept


def test_torn_pinch_is_tolerated_briefly_but_a_torn_cloth_elsewhere_is_not(small_tshirt, body_model, fast_config):
    """Edges torn at a pinch (vertices near trunk and limb at once) pass the check while few,
    below blowup_pinch_strain and shorter than blowup_pinch_time; the same tear away from any
    pinch, or lasting, is a blow-up."""
    import warp as wp

    skinner = BodySkinner(body_model, np.zeros(10), fast_config.body_inflation)
    sim = ClothSimulation(small_tshirt, skinner, fast_config)
    edges = sim.edges
    count = max(1, int(0.01 * len(edges)))  # 1 % of the edges: over BLOWUP_EDGE_SHARE, under PINCH_EDGE_SHARE
    # a patch of vertices around one vertex, its edges stretched to about 2.5 times their length
    centre = small_tshirt.vertices[0]
    order = np.argsort(np.linalg.norm(small_tshirt.vertices - centre, axis=1))
    x = small_tshirt.vertices.copy()
    moved = np.zeros(len(x), bool)
    for v in order:
        moved[v] = True
        if np.count_nonzero(moved[edges].sum(1) == 1) >= count:
            break
    x[moved] = centre + 2.5 * (x[moved] - centre)
    sim.set_positions(x)
    face = np.full((len(x), 2), -1, np.int32)

    with pytest.raises(SimulationError, match="blew up at frame 1"):
        sim.check("frame 1", 1 / 30)  # no pinch there: a blow-up
    face[moved | np.isin(np.arange(len(x)), edges[moved[edges].any(1)].ravel())] = (0, 0)
    sim._face = wp.array(face, dtype=wp.vec2i)
    frames = int(fast_config.blowup_pinch_time * 30)
    for k in range(frames):
        sim.check(f"frame {k}", 1 / 30)
    assert sim.pinch_frames == frames and sim.pinch_torn_share > 0.005
    with pytest.raises(SimulationError, match="pinched between body parts"):
        for k in range(3):
            sim.check("frame late", 1 / 30)
    sim.set_positions(small_tshirt.vertices)
    sim.check("recovered", 1 / 30)
    assert sim.pinch_time == 0.0
    x[moved] = centre + 8.0 * (x[moved] - centre) / 2.5  # far beyond blowup_pinch_strain
    sim.set_positions(x)
    with pytest.raises(SimulationError, match="blowup_pinch_strain"):
        sim.check("frame 2", 1 / 30)


def test_substeps_follow_a_limb_moving_into_the_garment(small_tshirt, body_model, fast_config):
    """A knee kicked up into the hem counts towards the substep count (it is far from the rest
    garment); a shin swinging as fast far below the garment does not."""
    skinner = BodySkinner(body_model, np.zeros(body_model.shape_count), fast_config.body_inflation, exclude_hands=True)

    def pose(joint: int, degrees: float) -> np.ndarray:
        rot = np.tile([0.0, 0.0, 0.0, 1.0], (24, 1))
        half = np.radians(degrees) / 2
        rot[joint] = [-np.sin(half), 0.0, 0.0, np.cos(half)]  # about -x: the thigh / shin forward
        return skinner.pose(rot, np.zeros(3))

    kick = ClothSimulation(small_tshirt, skinner, fast_config)
    kick.set_body(pose(1, 80.0))  # left hip flexed: the knee in front of the belly
    swing = ClothSimulation(small_tshirt, skinner, fast_config)
    swing.set_body(pose(4, 0.0))  # left knee straight: the shin far below the hem
    kicked = kick.advance(pose(1, 100.0), 1 / 30)
    swung = swing.advance(pose(4, 20.0), 1 / 30)
    assert swung == fast_config.min_substeps
    assert kicked > fast_config.min_substeps


def test_garment_covers_the_whole_motion_and_penetration_is_measured_at_body_frames(tmp_path, small_tshirt, body_model,
                                                                                       fast_config):
    """A motion that ends between two output samples (0.25 s at 60 Hz, output 30 fps): the garment
    gets one more sample at the motion's last instant, and the penetration is measured at every
    body frame, not only at the garment's samples."""
    from pxr import Usd

    config = dataclasses.replace(fast_config, settle_time=0.1, blend_time=0.0, output_fps=30.0)
    motion = procedural_motion("arms", duration=0.25, fps=60.0)
    animation = simulate_garment(small_tshirt, body_model, motion, config)
    # the samples in body frames (60 Hz): every 2nd frame of the 30 fps grid, then the last one (15)
    sample_frames = animation.times * motion.fps
    np.testing.assert_allclose(sample_frames, [0, 2, 4, 6, 8, 10, 12, 14, 15], atol=1e-9)
    body_frames = animation.metrics["penetration_share_body_frames"]
    assert len(body_frames) == motion.frame_count == 16
    assert animation.metrics["penetration_share_peak"] >= max(body_frames)
    path = write_garment_layer(tmp_path / "garment.usdc", animation, config)
    stage = Usd.Stage.Open(str(path))
    codes = stage.GetPrimAtPath("/Take/Garment").GetAttribute("points").GetTimeSamples()
    np.testing.assert_allclose([codes[-1], stage.GetEndTimeCode()], [7.5, 7.5])  # body frame 15 at 30 codes/s
    points, _, _ = read_garment_points(path)
    np.testing.assert_allclose(points[-1], animation.points[-1], atol=1e-6)
