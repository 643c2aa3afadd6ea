"""`pipeline garment fit`: recovery of known material and size, the command, and bad targets."""

from __future__ import annotations

import json

import numpy as np
import pytest

FIT_SETTINGS = {"garment_vertices": 300, "settle_time": 0.1, "blend_time": 0.1, "hold_time": 0.0}


def _settings(tmp_path) -> list[str]:
    sets = [f"simulate.{k}={v}" for k, v in FIT_SETTINGS.items()] + [f"simulate.garment_cache={tmp_path / 'garments'}"]
    return [arg for s in sets for arg in ("--set", s)] + ["--set", "output.report=false"]


@pytest.fixture(scope="module")
def fit_take(tmp_path_factory, body_model, write_body_layer):
    """A take folder with 0.3 s of the demo walk on the default body (mean shape), and a target
    garment layer simulated there with bend_compliance 0.03 (the default: 0.01)."""
    from pipeline.app.demo import make_demo
    from pipeline.core.config import SimulateConfig
    from pipeline.core.take import Take
    from stages.simulate import DrivingMotion, build_builtin_garment, simulate_garment
    from usd_out.garment import write_garment_layer

    root = tmp_path_factory.mktemp("fit")
    demo = make_demo(fps=30.0, seconds=0.3)
    motion = DrivingMotion(betas=np.zeros(body_model.shape_count), rotations=demo.local_rotations,
                           translation=demo.translation, fps=30.0)
    take = Take.from_directory(root / "take")
    take.directory.mkdir()
    write_body_layer(take.layer("body"), body_model, motion.rotations, motion.translation, fps=30.0)
    config = SimulateConfig(**FIT_SETTINGS, garment_cache=str(root / "garments"), bend_compliance=0.03)
    garment = build_builtin_garment("tshirt", body_model, motion.betas, vertex_count=300, cache_dir=root / "garments")
    target = write_garment_layer(root / "target.usdc", simulate_garment(garment, body_model, motion, config), config)
    return root, take.directory, target, garment


def _main(argv, capsys):
    from pipeline.app.cli import main

    status = main(argv)
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def test_fit_recovers_the_bending_and_writes_the_result(fit_take, capsys):
    root, take_dir, target, _ = fit_take
    status, out, err = _main(["garment", "fit", str(take_dir), "--target", str(target), "--params", "bend_compliance",
                              "--iterations", "6", "--json", *_settings(root)], capsys)
    assert status == 0, err
    result = json.loads(out)
    assert set(result["params"]) == {"bend_compliance"}
    assert len(result["loss"]) == 7 and result["loss"][-1] < 0.2 * result["loss"][0]
    assert abs(np.log10(result["params"]["bend_compliance"] / 0.03)) <= 0.1
    saved = json.loads((take_dir / "garment_fit.json").read_text())
    assert saved["params"] == result["params"] and saved["loss_kind"] == "vertex"
    assert saved["distance_rms_mm"]["after_resimulated"] < saved["distance_rms_mm"]["before"]
    assert (take_dir / "garment.usdc").is_file() and (take_dir / "take.usda").is_file()
    from pipeline.app.report import write_report

    html = write_report(take_dir).read_text()
    assert "Garment fit" in html and "bend_compliance" in html


def test_fit_recovers_bend_density_and_ease_from_the_demo_motion(body_model, tmp_path):
    """A target simulated with known values on the demo take's motion; the fit from the defaults
    recovers bend_compliance and areal_density within 0.1 decades and garment_ease within 5 mm."""
    from pipeline.app.demo import make_demo
    from pipeline.core.config import SimulateConfig
    from stages.simulate import DrivingMotion, build_builtin_garment
    from stages.simulate.differentiable import DifferentiableSimulation
    from stages.simulate.fit import fit_parameters, vertex_loss

    demo = make_demo(fps=30.0, seconds=0.4)
    motion = DrivingMotion(betas=demo.betas, rotations=demo.local_rotations, translation=demo.translation, fps=demo.fps)
    garment = build_builtin_garment("tshirt", body_model, demo.betas, vertex_count=250, cache_dir=tmp_path)
    config = SimulateConfig(settle_time=0.1, blend_time=0.1, hold_time=0.0, min_substeps=6)
    sim = DifferentiableSimulation(garment, body_model, motion, config, last_frame=len(demo.translation) - 1)
    frames = list(range(1, len(sim.times)))
    truth = {"bend_compliance": 10**-1.6, "areal_density": 0.25, "garment_ease": 0.025}
    target = sim.evaluate(truth, lambda points: (0.0, {}), frames, gradient=False).points
    result = fit_parameters(sim, vertex_loss(target), frames, list(truth), iterations=20)
    assert abs(np.log10(result.params["bend_compliance"] / truth["bend_compliance"])) <= 0.1, result.params
    assert abs(np.log10(result.params["areal_density"] / truth["areal_density"])) <= 0.1, result.params
    assert abs(result.params["garment_ease"] - truth["garment_ease"]) <= 0.005, result.params


def _write_obj(path, points, faces=None):
    lines = [f"v {x} {y} {z}" for x, y, z in points]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in (faces if faces is not None else [])]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_bad_targets_exit_2_with_one_line(fit_take, capsys, tmp_path):
    root, take_dir, target, garment = fit_take
    nan = garment.vertices.copy()
    nan[3] = np.nan
    empty_folder = tmp_path / "empty"
    empty_folder.mkdir()
    other_topology = tmp_path / "frames"
    other_topology.mkdir()
    _write_obj(other_topology / "frame_0001.obj", garment.vertices[:50])
    cases = {
        "NaN": (_write_obj(tmp_path / "nan.obj", nan, garment.faces), ["--target-frame", "2"]),
        "no .obj or .ply": (empty_folder, []),
        "another topology": (other_topology, []),
        "centimetres": (_write_obj(tmp_path / "cm.obj", garment.vertices * 100.0, garment.faces), ["--target-frame", "2"]),
        "--target-frame F": (_write_obj(tmp_path / "one.obj", garment.vertices, garment.faces), []),
        "no such target": (tmp_path / "missing.usdc", []),
        "outside the take": (target, ["--target-frame", "99"]),
    }
    for why, (path, extra) in cases.items():
        status, out, err = _main(["garment", "fit", str(take_dir), "--target", str(path), "--iterations", "1",
                                  *extra, *_settings(root)], capsys)
        assert status == 2, (why, err)
        assert why in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err, (why, err)
        assert str(path) in err, (why, err)
    status, _, err = _main(["garment", "fit", str(take_dir), "--target", str(target), "--params", "stiffness",
                            *_settings(root)], capsys)
    assert status == 2 and "stiffness" in err
