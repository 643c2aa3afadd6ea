"""User garments: reading, unit detection, placement, fitting; bad files are input errors (exit 2)."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.core.errors import InputError
from stages.simulate import detect_unit_scale, load_user_garment, read_mesh_file


def _write_obj(path, vertices, faces):
    lines = [f"v {x} {y} {z}" for x, y, z in vertices] + [f"f {a + 1}/1 {b + 1}/1 {c + 1}/1" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


def _tube(radius, height, y0, n_around=24, n_up=10):
    """A vertical open cylinder (a crude tube top) [any unit]."""
    verts, faces = [], []
    for i in range(n_up):
        for j in range(n_around):
            a = 2 * np.pi * j / n_around
            verts.append((radius * np.cos(a), y0 + height * i / (n_up - 1), radius * 0.8 * np.sin(a)))
    for i in range(n_up - 1):
        for j in range(n_around):
            a, b = i * n_around + j, i * n_around + (j + 1) % n_around
            faces += [(a, b + n_around, b), (a, a + n_around, b + n_around)]
    return np.array(verts), np.array(faces)


def test_unit_detection():
    """Pick m, cm or mm from the size of the mesh, and trust a unit the file states."""
    box = np.array([[0, 0, 0], [0.6, 0.7, 0.3]])
    assert detect_unit_scale(box)[0] == 1.0
    assert detect_unit_scale(box * 100)[0] == 0.01
    assert detect_unit_scale(box * 1000)[0] == 0.001
    assert detect_unit_scale(box * 100, 0.01)[0] == 0.01
    with pytest.raises(InputError, match="no unit"):
        detect_unit_scale(box * 1e6)


def test_user_obj_in_cm_is_detected_placed_and_fitted(tmp_path, body_model, small_tshirt, fast_config):
    """Place a T-shirt authored in cm, 1 m off and 5 % small: it ends on the torso, outside the body."""
    from stages.simulate import procedural_motion, simulate_garment

    centre = small_tshirt.vertices.mean(0)
    authored = ((small_tshirt.vertices - centre) * 0.95 + [0.3, 1.0, -0.2]) * 100.0  # cm, elsewhere
    garment = load_user_garment(_write_obj(tmp_path / "shirt.obj", authored, small_tshirt.faces), body_model)
    assert garment.needs_fitting
    assert np.ptp(garment.vertices[:, 1]) == pytest.approx(0.95 * np.ptp(small_tshirt.vertices[:, 1]), rel=1e-6)
    offset = garment.vertices.mean(0) - centre
    assert np.abs(offset).max() < 0.03  # back on the torso
    animation = simulate_garment(garment, body_model, procedural_motion("still", duration=0.1), fast_config)
    assert animation.metrics["fit_penetration_share"] <= fast_config.max_fit_penetration
    assert animation.metrics["penetration_share_peak"] == 0.0


def test_user_garment_too_small_for_the_body_is_an_input_error(tmp_path, body_model, fast_config):
    """Refuse a tube far narrower than the torso: fitting would tear it."""
    from stages.simulate import procedural_motion, simulate_garment

    v, f = _tube(4.0, 30.0, 0.0)
    garment = load_user_garment(_write_obj(tmp_path / "narrow.obj", v, f), body_model)
    with pytest.raises(InputError, match="narrow.obj"):
        simulate_garment(garment, body_model, procedural_motion("still", duration=0.1), fast_config)


def test_shared_example_tshirt_in_cm(body_model, shared_path):
    """Read the shared user T-shirt (cm, another avatar): metres, on the torso, sleeves to the sides."""
    garment = load_user_garment(shared_path("garments/tshirt_user_example.obj"), body_model)
    assert garment.vertex_count == 2799
    extent = np.ptp(garment.vertices, axis=0)
    assert 0.5 < extent[0] < 1.0 and 0.4 < extent[1] < 0.9
    top = garment.vertices[:, 1].max()
    assert abs(top - body_model.rest_joints()[12, 1]) < 0.08  # top near the neck joint
    assert abs(garment.vertices[:, 0].mean()) < 0.03


def test_usd_garment_with_its_own_unit(tmp_path, body_model):
    """Read a .usda mesh in cm (metersPerUnit 0.01) with a transform."""
    from pxr import Gf, Usd, UsdGeom

    v, f = _tube(14.0, 35.0, 0.0)
    path = tmp_path / "tube.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    xform = UsdGeom.Xform.Define(stage, "/G")
    xform.AddTranslateOp().Set(Gf.Vec3d(0, 50, 0))
    mesh = UsdGeom.Mesh.Define(stage, "/G/Tube")
    mesh.CreatePointsAttr([Gf.Vec3f(*p) for p in v])
    mesh.CreateFaceVertexCountsAttr([3] * len(f))
    mesh.CreateFaceVertexIndicesAttr(f.ravel().tolist())
    stage.Save()
    vertices, faces, unit = read_mesh_file(path)
    assert unit == 0.01 and len(faces) == len(f)
    assert vertices[:, 1].min() == pytest.approx(50.0)
    garment = load_user_garment(path, body_model)
    assert np.ptp(garment.vertices[:, 1]) == pytest.approx(0.35, rel=1e-5)


@pytest.mark.parametrize(
    "name, content, message",
    [
        ("empty.obj", "# nothing\n", "no mesh"),
        ("garbage.obj", "v 1 2\nf 1 2 3\n", "line 1"),
        ("index.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", "refers to vertex"),
        ("flat.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", "degenerate"),
        ("mesh.ply", "ply\n", "unsupported file type"),
        ("broken.usda", "#usda 1.0\n(((\n", "USD cannot open"),
        ("huge.obj", "v 0 0 0\nv 1e7 0 0\nv 0 1e7 0\nf 1 2 3\n", "no unit"),
    ],
)
def test_bad_garment_files_are_input_errors(tmp_path, body_model, name, content, message):
    """Reject unreadable, empty, inconsistent or implausible garment files with one clear line."""
    path = tmp_path / name
    path.write_text(content)
    with pytest.raises(InputError, match=message) as info:
        load_user_garment(path, body_model)
    assert "\n" not in str(info.value) and name in str(info.value)


def test_cli_bad_garment_exits_2(tmp_path, body_model, write_body_layer, capsys):
    """Run `pipeline simulate TAKE --garment bad.obj`: exit 2 with one error line, no layer written."""
    from pipeline.app.cli import main

    take = tmp_path / "take"
    take.mkdir()
    rotations = np.tile([0.0, 0.0, 0.0, 1.0], (2, 24, 1))
    write_body_layer(take / "body.usdc", body_model, rotations, np.zeros((2, 3)))
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0\n")
    assert main(["simulate", str(take), "--garment", str(bad), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.obj" in err[0]
    assert not (take / "garment.usdc").exists()
    assert main(["simulate", str(take), "--garment", "poncho", "--quiet"]) == 2
    assert main(["simulate", str(tmp_path / "missing"), "--quiet"]) == 2
