"""Hands in the pipeline: hand markers kept by ingest, solved on the body's wrists (or alone), the
body layer on SMPL-H's 52 joints; `pipeline demo --hands` and the Qualisys glove take end to end."""

from __future__ import annotations

import numpy as np
import pytest

from testdata import SHARED_DATA

QUALISYS_HAND = SHARED_DATA / "hands" / "qualisys_right_hand_fingers.tsv"


@pytest.fixture(scope="module")
def hands_demo(tmp_path_factory):
    """`pipeline demo --hands`, 1.5 s at 60 Hz, no garment: (summary, take folder)."""
    from pipeline.app.demo import DEMO_HANDS_TAKE_NAME, run_demo
    from pipeline.core.config import load_config

    out = tmp_path_factory.mktemp("hands_demo")
    summary = run_demo(out, load_config(), fps=60.0, seconds=1.5, hands=True, garment="none")
    return summary, out / DEMO_HANDS_TAKE_NAME


def _finger_ids(model):
    return [i for i, n in enumerate(model.joint_names) if any(f in n for f in ("thumb", "index", "middle", "ring", "pinky"))]


def test_ingest_keeps_the_hand_markers_beside_the_body_set(hands_demo):
    from pipeline.core.markers.hands import HAND_SETS
    from usd_out.markers import read_markers_layer

    _, take = hands_demo
    markers = read_markers_layer(take / "markers.usdc")
    assert markers.marker_set == "cmu41"
    assert set(HAND_SETS["glove"]) <= set(markers.labels)
    assert len(markers.labels) == 41 + len(HAND_SETS["glove"])


def test_the_hands_demo_solves_the_fingers(hands_demo):
    """The fingers of both hands against the demo's truth (measured on 4 s at 120 Hz: hand joints
    3.8 mm median / 6.5 p95, hand vertices 3.4 / 6.9, hand marker residual 0.3 mm median); the
    body layer holds 52 joints, the 24-joint view drops the fingers."""
    from pipeline.app.demo import make_demo
    from pipeline.core.body.forward import pose_body
    from pipeline.core.rig.quat import unitquat_to_rotmat
    from usd_out.body import read_body_layer

    _, take = hands_demo
    layer = read_body_layer(take / "body.usdc", hands=True)
    assert layer.has_hands and len(layer.joint_names) == 52
    body = read_body_layer(take / "body.usdc")
    assert len(body.joint_names) == 24 and body.local_rotations.shape[1] == 24
    np.testing.assert_array_equal(body.local_rotations[:, :22], layer.local_rotations[:, :22])

    model = layer.load_model()
    truth = make_demo(fps=60.0, seconds=1.5, hands=True)
    _, joints_true = pose_body(model, truth.betas, unitquat_to_rotmat(truth.local_rotations), truth.translation)
    _, joints = pose_body(model, layer.betas, unitquat_to_rotmat(layer.local_rotations), layer.translation)
    fingers = _finger_ids(model)
    error = np.linalg.norm(joints[:, fingers] - joints_true[:, fingers], axis=-1) * 1000.0
    assert np.median(error) <= 8.0 and np.percentile(error, 95) <= 20.0
    hand = [k for k, label in enumerate(layer.marker_labels) if label[1:4] in ("HND", "THB", "IDX", "MID", "RNG", "PNK")]
    assert len(hand) == 26
    assert np.nanmedian(layer.residuals[:, hand]) * 1000.0 <= 5.0  # the target (refined)
    # the fingers move: the fist is far from the open hand
    spread = np.linalg.norm(joints[:, fingers] - joints[:, fingers].mean(0), axis=-1).max()
    assert spread > 0.02


def test_a_body_sets_thumb_marker_holds_the_thumb_where_the_hand_is_solved():
    """The demo's left glove without its thumb-tip marker, the same marker worn as the body set's
    LTHMB (at the thumb tip: `hands.BODY_HAND_SITES`): the hand solve fits it on the thumb's last
    bone, so the left thumb's tip comes out nearer the truth than with no marker there (2.7 vs
    6.1 mm median vertex error), and the 52-joint result holds LTHMB once, at the hand's fit."""
    import dataclasses

    from pipeline.app.demo import make_demo
    from pipeline.core.body import load_body_model
    from pipeline.core.body.forward import pose_body
    from pipeline.core.config import load_config
    from pipeline.core.markers.data import MarkerData
    from pipeline.core.rig.quat import unitquat_to_rotmat
    from stages.solve.inference import solve_markers
    from stages.solve.with_hands import add_hands, body_hand_markers

    model = load_body_model("default", hands=True)
    truth = make_demo(fps=60.0, seconds=1.5, hands=True, model=model)
    labels = ["LTHMB" if label == "LTHBT" else label for label in truth.labels]
    F, M = truth.markers.shape[:2]
    take = MarkerData(labels=tuple(labels), raw_labels=tuple(labels), positions=truth.markers.astype(np.float32), valid=np.ones((F, M), bool),
                      frame_numbers=np.arange(F), fps=truth.fps, marker_set="cmu41")
    assert body_hand_markers(take.labels, "L") == {"LTHBT": "LTHMB"} and body_hand_markers(truth.labels, "L") == {}
    kept = [k for k, label in enumerate(labels) if label != "LTHMB"]
    without = dataclasses.replace(take, labels=tuple(labels[k] for k in kept), raw_labels=tuple(labels[k] for k in kept),
                                  positions=take.positions[:, kept], valid=take.valid[:, kept])
    body = solve_markers(take, load_config())
    thumb_tip = np.flatnonzero(model.weights.argmax(1) == model.joint_names.index("left_thumb3"))
    true_vertices, _ = pose_body(model, truth.betas, unitquat_to_rotmat(truth.local_rotations), truth.translation)

    def thumb_error(solved) -> float:
        vertices, _ = pose_body(model, solved.betas, unitquat_to_rotmat(solved.local_rotations), solved.translation)
        return float(np.median(np.linalg.norm(vertices[:, thumb_tip] - true_vertices[:, thumb_tip], axis=-1))) * 1000.0

    held, free = add_hands(take, model, body, steps=100), add_hands(without, model, body, steps=100)
    assert held.marker_labels.count("LTHMB") == 1 and "LTHBT" not in held.marker_labels
    thumb = held.marker_labels.index("LTHMB")
    assert np.nanmedian(held.residuals[:, thumb]) * 1000.0 < 5.0
    assert thumb_error(held) < 0.7 * thumb_error(free), (thumb_error(held), thumb_error(free))


@pytest.mark.skipif(not QUALISYS_HAND.exists(), reason="needs ../shared/data/hands")
def test_a_qualisys_glove_take_alone_runs_end_to_end(tmp_path):
    """A TSV with a glove and no body markers: ingest keeps the 13 hand markers (set "hands"),
    the solve fits the hand with the wrist from the back of the hand, the body layer has 52
    joints (the body hanging from the wrist) and the run's residual is the hand's."""
    from pipeline.app.runner import run_take
    from pipeline.core.config import load_config
    from usd_out.body import read_body_layer
    from usd_out.markers import read_markers_layer

    summary = run_take(QUALISYS_HAND, tmp_path, load_config(), garment="none", frames="1:300")
    take = tmp_path / QUALISYS_HAND.stem
    markers = read_markers_layer(take / "markers.usdc")
    assert markers.marker_set == "hands" and len(markers.labels) == 13
    layer = read_body_layer(take / "body.usdc", hands=True)
    assert len(layer.joint_names) == 52
    # measured on these 300 frames: 0.6 mm median, 1.8 mm p95 (the target: median <= 5 refined)
    assert np.nanmedian(layer.residuals) * 1000.0 <= 5.0
    assert np.nanpercentile(layer.residuals[np.isfinite(layer.residuals)], 95) * 1000.0 <= 12.0
    assert summary["stages"]["solve"]["status"] == "ran"


def test_exports_carry_the_fingers(hands_demo):
    """AMASS-style npz in SMPL-H's layout (156 pose values) and a BVH with the 52 joints."""
    from pipeline.app.exports import export_take, load_amass
    from pipeline.core.rig.bvh import read_bvh
    from pipeline.core.take import Take
    from usd_out.body import read_body_layer

    _, take_dir = hands_demo
    take = Take.from_directory(take_dir)
    paths = export_take(take, ["amass", "bvh"])
    with np.load(paths["amass"]) as data:
        assert data["poses"].shape[1] == 156 and str(data["surface_model_type"]) == "default_hands"
        layer = read_body_layer(take_dir / "body.usdc", hands=True)
        assert data["poses"].shape[0] == layer.frame_count
        # the fingers' axis-angles are the layer's (local rotations do not change with the up axis)
        fingers = data["poses"].reshape(layer.frame_count, 52, 3)[:, 22:]
        assert np.abs(fingers).max() > 0.5
    assert load_amass(paths["amass"]).poses.shape[1] == 72  # a 24-joint reader keeps the body
    bvh = read_bvh(paths["bvh"])
    assert len(bvh.joint_names) == 52 and "right_index3" in bvh.joint_names


def test_the_report_plots_the_finger_curls(hands_demo, hands_model=None):
    """report.html has a curl chart per hand; the curls follow the demo's fist (~250 deg summed
    over a finger's three joints) and open hand (~0)."""
    from pipeline.app.report.analysis import finger_curl_curves
    from usd_out.body import read_body_layer

    _, take = hands_demo
    html = (take / "report.html").read_text()
    assert "Finger curl, left hand" in html and "Finger curl, right hand" in html
    layer = read_body_layer(take / "body.usdc", hands=True)
    charts = dict(finger_curl_curves(layer.local_rotations, layer.joint_names, layer.load_model()))
    index = dict(charts["Finger curl, right hand"])["index"]
    assert index.max() > 150.0 and index.min() < 40.0
    assert finger_curl_curves(layer.local_rotations[:, :24], layer.joint_names[:24], layer.load_model()) == []


def test_the_preview_of_hands_alone_shows_the_hands_without_a_floor(hands_demo):
    """Labelled as a take of hands alone (its body markers dropped), the demo's previews draw only
    the vertices skinned to the hands (the rest of such a body hangs from the wrist), each tile
    centred on its hand, no floor; the same take with its body draws the whole body on a floor."""
    import dataclasses

    from pipeline.app.report.data import load_take_data
    from pipeline.app.report.preview import _faces, _facing, _frame_scenes, build_scenes, hands_alone
    from pipeline.core.markers.hands import HANDS_ONLY, hand_labels_of

    _, take = hands_demo
    data = load_take_data(take)
    whole = build_scenes(data, 3)
    assert not hands_alone(data) and _frame_scenes(whole, _facing(data), 200, 280).floor is not None
    hand = np.isin(data.markers.labels, hand_labels_of(data.markers.labels))
    markers = dataclasses.replace(data.markers, marker_set=HANDS_ONLY, labels=tuple(np.asarray(data.markers.labels)[hand]),
                                  positions=data.markers.positions[:, hand], valid=data.markers.valid[:, hand])
    alone = dataclasses.replace(data, markers=markers)
    assert hands_alone(alone)
    scenes = build_scenes(alone, 3)
    faces, _ = _faces(alone)
    shown = scenes[0].body.shape[0]
    assert 0 < shown < whole[0].body.shape[0] // 3  # two hands (the default body's are finely meshed), not the body
    assert faces.max() < shown and faces.shape[0] > shown  # a closed-enough surface over those vertices
    # every hand vertex lies within a hand's length of one of the two wrists' markers
    for scene in scenes:
        nearest = np.linalg.norm(scene.body[:, None] - scene.observed[None], axis=-1).min(1)
        assert nearest.max() < 0.12
    framing = _frame_scenes(scenes, _facing(alone), 200, 280, hands=True)
    assert framing.floor is None and framing.centre_y is None
