"""Shipped marker sets: label mapping, detection, anatomy of the authored patches, file format."""

import json
import subprocess
import sys

import numpy as np
import pytest

from testdata import shared_file
from pipeline.core.body import SMPL_JOINT_NAMES, load_body_model
from pipeline.core.errors import InputError
from pipeline.core.markers import SET_LABELS, SUPERSET_LABELS, detect_marker_set, match_labels, mirror_label, resolve_label
from pipeline.core.markers.build_layouts import _skin_faces
from pipeline.core.markers.layout import load_layout, read_layout_file, write_layout_file

SETS = ("cmu41", "pig39", "mosh", "superset")


@pytest.fixture(scope="module")
def body():
    return load_body_model("default")


@pytest.fixture(scope="module")
def layouts():
    return {name: load_layout(name) for name in SETS}


def _c3d_labels(name: str) -> list[str]:
    ezc3d = pytest.importorskip("ezc3d")
    return list(ezc3d.c3d(str(shared_file(f"c3d/{name}")))["parameters"]["POINT"]["LABELS"]["value"])


@pytest.mark.parametrize("file, set_name, count", [("cmu_85_02.c3d", "cmu41", 41), ("pig_tennis_serve.c3d", "pig39", 39)])
def test_real_labels_map_and_detect(file, set_name, count):
    """Map every label of the real take to its set and detect that set automatically."""
    labels = _c3d_labels(file)
    match = match_labels(labels, set_name)
    assert len(match.mapped) == count and not match.unknown
    assert detect_marker_set(labels).set_name == set_name


def test_aliases_and_prefixes():
    """Resolve vendor aliases and prefixes case-insensitively, set-aware."""
    assert resolve_label("Derrick:rbak", "pig39") == "RBAK"
    assert resolve_label("Male:RBAC", "superset") == "RSCAP"
    assert resolve_label("RBAK", "cmu41") is None  # MoSh's upper-back RBAK is not CMU's RBAC
    assert resolve_label("L_IAS", "pig39") == "LASI"
    assert resolve_label("L_IAS", "cmu41") == "LFWT"
    assert resolve_label("LIWR", "pig39") == "LWRA"
    assert resolve_label("CV7", "mosh") == "C7"
    assert resolve_label("*12", "superset") is None


def test_detection_rejects_unknown_labels():
    """Refuse a label list that fits no set, showing the first labels."""
    with pytest.raises(InputError, match="FOOT_MARKER1"):
        detect_marker_set(["Foot_Marker1", "Foot_Marker2", "Knee_Marker1"])


def test_sets_have_their_labels(layouts):
    """Carry exactly the labels of each set; the superset is the synonym-merged union."""
    for name in ("cmu41", "pig39", "mosh"):
        assert layouts[name].labels == SET_LABELS[name]
    assert layouts["superset"].labels == SUPERSET_LABELS
    assert len(SET_LABELS["cmu41"]) == 41 and len(SET_LABELS["pig39"]) == 39


def test_patch_sizes_and_outward_surface(body, layouts):
    """Patches have 5-80 skin vertices whose normals agree, and marker centres lie outside the body."""
    skin = np.zeros(body.vertex_count, dtype=bool)
    skin[np.unique(_skin_faces(body))] = True
    normals = body.rest_normals
    for layout in layouts.values():
        positions = layout.marker_positions(body.v_template, normals)
        for label, patch, pos in zip(layout.labels, layout.patches, positions):
            assert 5 <= len(patch) <= 80, label
            assert skin[patch].all(), label
            mean_n = normals[patch].mean(axis=0)
            assert (normals[patch] @ mean_n > 0).all(), label
            assert _winding_number(pos, body.v_template, body.faces) < 0.5, f"{label} inside the body"


def _winding_number(point, vertices, faces) -> float:
    """Generalised winding number of a closed mesh at `point` (1 inside, 0 outside)."""
    a, b, c = (vertices[faces[:, k]] - point for k in range(3))
    la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
    det = np.einsum("ij,ij->i", a, np.cross(b, c))
    div = la * lb * lc + np.einsum("ij,ij->i", a, b) * lc + np.einsum("ij,ij->i", b, c) * la + np.einsum("ij,ij->i", c, a) * lb
    return float(np.sum(2 * np.arctan2(det, div)) / (4 * np.pi))


def test_left_right_pairs_mirror(body, layouts):
    """Each L/R pair mirrors within 2 cm."""
    pos = dict(zip(layouts["superset"].labels, layouts["superset"].marker_positions(body.v_template, body.rest_normals)))
    pairs = [(l, mirror_label(l)) for l in pos if l.startswith("L") and mirror_label(l) in pos]
    assert len(pairs) > 30
    for left, right in pairs:
        assert np.linalg.norm(pos[left] * [-1, 1, 1] - pos[right]) < 0.02, (left, right)


def test_anatomical_placement(body, layouts):
    """Ankle and knee markers near their joints, head markers above the neck, left markers on the left."""
    joints = dict(zip(SMPL_JOINT_NAMES, body.rest_joints()))
    for layout in layouts.values():
        pos = dict(zip(layout.labels, layout.marker_positions(body.v_template, body.rest_normals)))
        for side, name in (("L", "left"), ("R", "right")):
            assert np.linalg.norm(pos[f"{side}ANK"] - joints[f"{name}_ankle"]) < 0.07
            # the knee's spot is placed from Anny's knee bone head, 36 mm above the knee joint
            assert np.linalg.norm(pos[f"{side}KNE"] - joints[f"{name}_knee"]) < 0.08
            for head in ("FHD", "BHD"):
                assert pos[f"{side}{head}"][1] > joints["neck"][1] + 0.05
            sign = 1 if side == "L" else -1
            assert all(sign * p[0] > 0.01 for l, p in pos.items() if l.startswith(side) and l[1:] != "BAC" and f"{'R' if side == 'L' else 'L'}{l[1:]}" in pos)
        for front, back in (("CLAV", "C7"), ("STRN", "T10")):
            if front in pos and back in pos:
                assert pos[front][2] > pos[back][2] + 0.08
        if "LHEE" in pos:
            assert pos["LTOE"][2] > pos["LHEE"][2] + 0.1


def test_layout_file_round_trip(tmp_path, body, layouts):
    """Export and re-import a set in the moshpp format unchanged; single ints are accepted."""
    original = layouts["cmu41"]
    path = write_layout_file(original, tmp_path / "cmu41.json")
    again = read_layout_file(path, vertex_count=body.vertex_count)
    assert sorted(again.labels) == sorted(original.labels)
    for label in original.labels:
        np.testing.assert_array_equal(again.patches[again.index(label)], original.patches[original.index(label)])
        assert again.distance_from_skin[again.index(label)] == original.distance_from_skin[original.index(label)]
    data = json.loads(path.read_text())
    distances = sorted(entry["distance_from_skin"] for entry in data["markersets"])
    # Skin markers 9.5 mm off the skin, CMU's wrist-bar markers ~39 mm.
    assert distances == pytest.approx([0.0095, 0.039])
    data["markersets"][0]["indices"]["C7"] = 1234
    path.write_text(json.dumps(data))
    assert list(read_layout_file(path).patches[again.index("C7")]) == [1234]


@pytest.mark.parametrize("content, problem", [
    ("{", "not a JSON"), ('{"markersets": 3}', "markersets"),
    ('{"markersets": [{"indices": {"C7": [99999999]}}]}', "vertex 99999999"),
    ('{"markersets": [{"indices": {"C7": []}}]}', "C7"),
])
def test_bad_user_layout(tmp_path, body, content, problem):
    """Reject broken user layouts naming the file and the problem."""
    path = tmp_path / "user.json"
    path.write_text(content)
    with pytest.raises(InputError, match=problem):
        read_layout_file(path, vertex_count=body.vertex_count)
    proc = subprocess.run([sys.executable, "-m", "pipeline", "markers", "import", str(path)], capture_output=True, text=True)
    assert proc.returncode == 2 and str(path) in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_cli_markers_show():
    """`pipeline markers show cmu41` lists every label with its patch size and position."""
    proc = subprocess.run([sys.executable, "-m", "pipeline", "markers", "show", "cmu41", "--json"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    rows = json.loads(proc.stdout)["markers"]
    assert [r["label"] for r in rows] == list(SET_LABELS["cmu41"])
    assert all(5 <= r["patch_vertices"] <= 80 and len(r["position_m"]) == 3 for r in rows)


def test_shipped_superset_is_the_authored_one(body, layouts):
    """Rebuild the superset layout from its anatomical definitions (`build_layouts`): the shipped
    file holds exactly those patches (leg sites from the body's `site_joints`)."""
    from pipeline.core.markers.build_layouts import author_superset

    authored = author_superset(body)
    shipped = layouts["superset"]
    assert authored.labels == shipped.labels
    for label, a, s in zip(shipped.labels, authored.patches, shipped.patches):
        assert list(a) == list(s), label
