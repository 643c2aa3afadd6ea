"""The stage runner: chaining, up-to-date skips, stale re-runs, failures, bad input, exports.

These tests run the real ingest stage on the built-in demo take and a stand-in solve/simulate
(tests/runner/conftest.py) that follow the stage contract, so they do not depend on the real
solver being installed.
"""

from __future__ import annotations

import json
import shutil
import sys

import numpy as np
import pytest

pytest.importorskip("pxr")
from pxr import Usd  # noqa: E402

from pipeline.app.cli import main  # noqa: E402
from pipeline.core.config import load_config  # noqa: E402
from pipeline.core.errors import InputError  # noqa: E402
from pipeline.app.runner import StageFailed, run_take  # noqa: E402
from pipeline.core.take import Take  # noqa: E402
from usd_out.compose import sublayer_paths  # noqa: E402
from usd_out.validate import validate_layer  # noqa: E402


def _statuses(summary):
    return {name: st["status"] for name, st in summary["stages"].items()}


def _cli(capsys, *argv):
    """Run `pipeline ...` in this process; return (exit status, stdout, stderr)."""
    status = main(list(argv))
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def test_a_broken_stage_is_an_import_error(tmp_path):
    """A stage package that fails to import stops the CLI loudly (exit 1, the error named), never
    a run that quietly leaves the stage out."""
    import subprocess

    broken = tmp_path / "stages" / "simulate"
    broken.mkdir(parents=True)
    (broken / "__init__.py").write_text("raise ImportError('simulate is broken on purpose')\n")
    script = (
        "import sys, stages; stages.__path__.insert(0, sys.argv[1]);"
        "from pipeline.app.cli import main; sys.exit(main(['run', 'x.c3d']))"
    )
    proc = subprocess.run([sys.executable, "-c", script, str(tmp_path / "stages")], capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0
    assert "simulate is broken on purpose" in proc.stderr


def test_chain_composes_root_layer_and_metrics(fake_stages, demo_c3d, tmp_path):
    """Run ingest, solve and simulate; the root layer sublayers them strongest first and validates."""
    summary = run_take(demo_c3d, tmp_path, load_config())
    assert _statuses(summary) == {"ingest": "ran", "solve": "ran", "simulate": "ran", "retarget": "off"}
    take = Take.for_source(demo_c3d, tmp_path)
    root = take.root_layer
    assert summary["root_layer"] == str(root)
    assert [p.name for p in sublayer_paths(root)] == ["garment.usdc", "body.usdc", "markers.usdc"]
    stage = Usd.Stage.Open(str(root))
    assert stage.GetPrimAtPath("/Take/Body/Mesh") and stage.GetPrimAtPath("/Take/Markers")
    assert stage.GetPrimAtPath("/Take/Garment")
    assert stage.GetTimeCodesPerSecond() == 60.0
    for layer in (root, *sublayer_paths(root)):
        assert validate_layer(layer) == [], layer
    assert summary["frames"] == 60 and summary["fps"] == 60.0
    assert summary["residual_median_mm"] > 0 and summary["residual_p95_mm"] >= summary["residual_median_mm"]
    assert summary["penetration"] == pytest.approx(0.0012)
    metrics = json.loads(take.metrics_path.read_text())
    assert {"ingest", "solve", "simulate", "run"} <= set(metrics)
    assert metrics["run"]["stages"]["solve"]["status"] == "ran"


def test_second_run_skips_up_to_date_stages(fake_stages, demo_c3d, tmp_path, capsys):
    """Run twice: the second run says "up to date" for every stage and computes nothing."""
    config = load_config()
    run_take(demo_c3d, tmp_path, config)
    before = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "demo_walk").glob("*.usdc")}
    status, out, err = _cli(capsys, "run", str(demo_c3d), "--out", str(tmp_path))
    assert status == 0 and err == ""
    assert out.count(": up to date (") == 3, out  # the status lines, then the table
    assert "ingest" in out and "up to date" in out
    assert fake_stages.solve.calls == ["demo_walk"] and fake_stages.simulate.calls == ["demo_walk"]
    after = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "demo_walk").glob("*.usdc")}
    assert before == after


def test_changed_config_reruns_the_stale_stage_and_those_after_it(fake_stages, demo_c3d, tmp_path, capsys):
    """Change an ingest key: ingest and everything downstream re-run; a solve key: solve onward only."""
    run_take(demo_c3d, tmp_path, load_config())
    status, out, _ = _cli(capsys, "run", str(demo_c3d), "--out", str(tmp_path), "--json",
                          "--set", "ingest.min_mapped_markers=5")
    assert status == 0
    summary = json.loads(out)
    assert _statuses(summary) == {"ingest": "ran", "solve": "ran", "simulate": "ran", "retarget": "off"}
    status, out, _ = _cli(capsys, "run", str(demo_c3d), "--out", str(tmp_path), "--json",
                          "--set", "ingest.min_mapped_markers=5", "--set", "solve.batch_size=64")
    assert _statuses(json.loads(out)) == {"ingest": "up to date", "solve": "ran", "simulate": "ran", "retarget": "off"}
    status, out, _ = _cli(capsys, "run", str(demo_c3d), "--out", str(tmp_path), "--json",
                          "--set", "ingest.min_mapped_markers=5", "--set", "solve.batch_size=64")
    assert set(_statuses(json.loads(out)).values()) == {"up to date", "off"}
    assert len(fake_stages.solve.calls) == 3


def test_from_only_and_force(fake_stages, demo_c3d, tmp_path, capsys):
    """run_take: --from selects a stage and the later ones, --only just one, both with the up-to-date
    check; force re-runs. On the command line --from / --only mean "re-run"."""
    config = load_config()
    run_take(demo_c3d, tmp_path, config)
    assert _statuses(run_take(demo_c3d, tmp_path, config, from_stage="solve")) == {
        "ingest": "kept", "solve": "up to date", "simulate": "up to date", "retarget": "off"}
    assert _statuses(run_take(demo_c3d, tmp_path, config, from_stage="solve", force=True)) == {
        "ingest": "kept", "solve": "ran", "simulate": "ran", "retarget": "off"}
    assert _statuses(run_take(demo_c3d, tmp_path, config, only="solve", force=True)) == {"ingest": "kept", "solve": "ran"}
    assert _statuses(run_take(demo_c3d, tmp_path, config, force=True)) == {
        "ingest": "ran", "solve": "ran", "simulate": "ran", "retarget": "off"}
    status, out, _ = _cli(capsys, "run", str(demo_c3d), "--out", str(tmp_path), "--only", "simulate", "--json")
    assert status == 0 and _statuses(json.loads(out)) == {"ingest": "kept", "solve": "kept", "simulate": "ran"}


def test_garment_none_leaves_the_garment_out(fake_stages, demo_c3d, tmp_path):
    """--garment none switches the simulate stage off and keeps garment.usdc out of the root layer."""
    run_take(demo_c3d, tmp_path, load_config())
    summary = run_take(demo_c3d, tmp_path, load_config(), garment="none")
    assert _statuses(summary)["simulate"] == "off" and "penetration" not in summary
    assert [p.name for p in sublayer_paths(summary["root_layer"])] == ["body.usdc", "markers.usdc"]


def test_stage_failing_midway_keeps_earlier_layers(fake_stages, demo_c3d, tmp_path, capsys, monkeypatch, leftovers):
    """Fail the solve mid-write: exit 2 with one line, markers intact, no body/root/metrics half-written."""
    monkeypatch.setattr(fake_stages.solve, "run", _failing_run(fake_stages.solve))
    status, out, err = _cli(capsys, "run", str(demo_c3d), "--out", str(tmp_path))
    assert status == 2
    lines = err.strip().splitlines()
    assert lines[-1].startswith("pipeline run: error: solve: ") and "failed on purpose" in lines[-1]
    assert len([line for line in lines if line.startswith("pipeline run")]) == 1
    take_dir = tmp_path / "demo_walk"
    assert sorted(p.name for p in take_dir.iterdir()) == ["markers.usdc", "metrics.json"]
    assert validate_layer(take_dir / "markers.usdc") == []
    assert "run" not in json.loads((take_dir / "metrics.json").read_text())
    assert leftovers(take_dir) == []


def _failing_run(module):
    from pipeline.core.body import load_body_model
    from usd_out.body import BodyLayerWriter
    from usd_out.stage import Provenance

    def run(take, config, progress):
        model = load_body_model("default")
        quats = np.zeros((16, 24, 4))
        quats[..., 3] = 1.0
        with BodyLayerWriter(take.layer("body"), model, np.zeros(10), Provenance(stage="solve"), fps=60.0,
                             first_frame=1, last_frame=60) as writer:
            writer.append(quats, np.zeros((16, 3)), np.arange(1, 17))
            raise RuntimeError("the stand-in solve failed on purpose")

    return run


def test_failure_after_a_good_run_keeps_the_old_root_layer(fake_stages, demo_c3d, tmp_path, monkeypatch, leftovers):
    """Re-run with a failing solve: the previous body layer, root layer and run metrics stay."""
    run_take(demo_c3d, tmp_path, load_config())
    take_dir = tmp_path / "demo_walk"
    kept = {name: (take_dir / name).read_bytes() for name in ("body.usdc", "demo_walk.usda")}
    run_metrics = json.loads((take_dir / "metrics.json").read_text())["run"]
    monkeypatch.setattr(fake_stages.solve, "run", _failing_run(fake_stages.solve))
    with pytest.raises(StageFailed, match="solve"):
        run_take(demo_c3d, tmp_path, load_config(), force=True)
    assert {name: (take_dir / name).read_bytes() for name in kept} == kept
    assert json.loads((take_dir / "metrics.json").read_text())["run"] == run_metrics
    assert leftovers(take_dir) == []


def test_invalid_layer_is_never_written_and_reported(fake_stages, demo_c3d, tmp_path, monkeypatch, leftovers):
    """A stage authoring a layer that fails UsdValidation: exit 2 naming it, no file under its name."""
    from pxr import Sdf, UsdGeom

    from usd_out.stage import Provenance, write_layer_stage

    def run(take, config, progress):
        with write_layer_stage(take.layer("body"), Provenance(stage="solve"), time_codes_per_second=60.0,
                               start_time_code=1.0, end_time_code=60.0) as stage:
            mesh = UsdGeom.Mesh.Define(stage, "/Take/Body")  # a skel binding outside any SkelRoot
            mesh.GetPrim().CreateRelationship("skel:skeleton").SetTargets([Sdf.Path("/Take/Body")])
        return [take.layer("body")]

    monkeypatch.setattr(fake_stages.solve, "run", run)
    with pytest.raises(StageFailed, match="body.usdc fails USD validation"):
        run_take(demo_c3d, tmp_path, load_config())
    assert not (tmp_path / "demo_walk" / "body.usdc").exists()
    assert (tmp_path / "demo_walk" / "markers.usdc").is_file()
    assert leftovers(tmp_path / "demo_walk") == []


@pytest.mark.parametrize(
    "argv, message",
    [
        (["{missing}"], "no such take file"),
        (["{take}", "--out", "{file}/sub"], "cannot write the take's output there"),
        (["{take}", "--garment", "kilt"], "unknown garment"),
        (["{take}", "--garment", "{tmp}/nothing.obj"], "no such garment file"),
        (["{take}", "--rig", "robot"], "unknown rig"),
        (["{take}", "--only", "paint"], "unknown stage"),
        (["{take}", "--from", "simulate"], "body.usdc: missing; run the solve stage first"),
        (["{take}", "--export", "fbx"], "unknown format"),
        (["{take}", "--from", "solve", "--only", "solve"], "exclude each other"),
    ],
)
def test_bad_input_exits_2_with_one_line_and_writes_nothing(fake_stages, demo_c3d, tmp_path, capsys, argv, message):
    """Reject each bad input before any stage runs: exit 2, one line naming the problem, no files."""
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    out = tmp_path / "out"
    values = {"missing": str(tmp_path / "nope.c3d"), "take": str(demo_c3d), "file": str(blocker), "tmp": str(tmp_path)}
    args = [a.format(**values) for a in argv]
    if "--out" not in args:
        args += ["--out", str(out)]
    status, stdout, err = _cli(capsys, "run", *args)
    assert status == 2, err
    assert len(err.strip().splitlines()) == 1 and message in err, err
    assert stdout == ""
    assert not out.exists() or not any(p.suffix in (".usdc", ".usda") for p in out.rglob("*"))


def test_unknown_take_format_fails_in_ingest_with_one_line(fake_stages, tmp_path, capsys):
    """Give a text file as the take: exit 2 from the ingest stage, nothing but the folder left."""
    bogus = tmp_path / "notes.c3d"
    bogus.write_text("this is not a capture\n")
    status, _, err = _cli(capsys, "run", str(bogus), "--out", str(tmp_path / "out"))
    assert status == 2 and err.startswith("pipeline run: error: ingest: ") and len(err.strip().splitlines()) == 1
    assert not list((tmp_path / "out").rglob("*.usd*"))


def test_amass_export_round_trips_through_our_loader(fake_stages, demo_c3d, tmp_path):
    """Export AMASS npz and BVH; the npz loads back to the body layer's motion, the BVH re-reads."""
    from pipeline.app.exports import AMASS_KEYS, load_amass
    from pipeline.core.rig.bvh import read_bvh
    from pipeline.core.rig.motion import forward_kinematics
    from usd_out.body import read_body_layer

    summary = run_take(demo_c3d, tmp_path, load_config(), exports=("amass", "bvh"))
    take_dir = tmp_path / "demo_walk"
    assert summary["exports"] == {"amass": str(take_dir / "demo_walk_poses.npz"), "bvh": str(take_dir / "demo_walk.bvh")}
    with np.load(summary["exports"]["amass"]) as data:
        assert set(AMASS_KEYS) <= set(data.files)
        assert data["poses"].shape == (60, 72) and data["trans"].shape == (60, 3)
        assert float(data["mocap_framerate"]) == 60.0 and str(data["gender"]) == "neutral"
    body = read_body_layer(take_dir / "body.usdc", markers=False)
    motion = load_amass(summary["exports"]["amass"])
    np.testing.assert_allclose(motion.trans, body.translation, atol=1e-9)
    dots = np.abs(np.sum(motion.local_rotations * body.local_rotations, axis=-1))
    assert np.all(dots > 1.0 - 1e-6)  # the layer stores float32 quaternions
    z_up = load_amass(summary["exports"]["amass"], up="z")
    pelvis_y_up = body.rest_joints[0] + body.translation
    np.testing.assert_allclose(body.rest_joints[0] + z_up.trans,
                               np.stack([pelvis_y_up[:, 0], -pelvis_y_up[:, 2], pelvis_y_up[:, 1]], axis=1), atol=1e-9)

    bvh = read_bvh(summary["exports"]["bvh"])
    assert sorted(bvh.joint_names) == sorted(body.joint_names) and bvh.frame_count == 60
    from pipeline.core.body import SMPL_PARENTS

    parents = np.asarray(SMPL_PARENTS)
    offsets = body.rest_joints.copy()
    offsets[1:] -= body.rest_joints[parents[1:]]
    _, expected = forward_kinematics(parents, body.local_rotations, offsets, body.rest_joints[0] + body.translation)
    order = [bvh.joint_names.index(name) for name in body.joint_names]
    np.testing.assert_allclose(bvh.world_positions()[:, order], expected, atol=1e-4)  # BVH text: 6 decimals


def test_amass_loader_rejects_foreign_files(tmp_path):
    """Name the file and the missing keys for an npz that is not AMASS-style."""
    from pipeline.app.exports import load_amass

    path = tmp_path / "other.npz"
    np.savez(path, a=np.zeros(3))
    with pytest.raises(InputError, match="missing trans, poses, betas, mocap_framerate"):
        load_amass(path)
    with pytest.raises(InputError, match="no such AMASS file"):
        load_amass(tmp_path / "none.npz")


def test_run_take_defaults_and_moved_out_dir(fake_stages, demo_c3d, tmp_path, monkeypatch):
    """Write under [output] dir when no out_dir is given; the take folder works after a move."""
    monkeypatch.chdir(tmp_path)
    config = load_config(overrides=["output.dir=\"renders\""])
    summary = run_take(demo_c3d, None, config)
    assert summary["directory"] == str(tmp_path.joinpath("renders", "demo_walk").relative_to(tmp_path))
    shutil.move("renders", "moved")
    stage = Usd.Stage.Open(str(tmp_path / "moved" / "demo_walk" / "demo_walk.usda"))
    assert stage.GetPrimAtPath("/Take/Body/Skeleton")


def test_rigs_add_retarget_layers_strongest_first(fake_stages, demo_c3d, tmp_path):
    """Retarget onto the body rig: retarget_body.usdc is written and is the strongest sublayer."""
    summary = run_take(demo_c3d, tmp_path, load_config(), rigs=["body"], garment="none")
    assert _statuses(summary)["retarget"] == "ran"
    assert summary["stages"]["retarget"]["layers"] == ["retarget_body.usdc"]
    root = summary["root_layer"]
    assert [p.name for p in sublayer_paths(root)] == ["retarget_body.usdc", "body.usdc", "markers.usdc"]
    for layer in (root, *sublayer_paths(root)):
        assert validate_layer(layer) == [], layer
    # One character at a time: the solved body by default, the rig when the variant says so.
    stage = Usd.Stage.Open(str(root))
    take = stage.GetPrimAtPath("/Take")
    characters = take.GetVariantSets().GetVariantSet("character")
    assert characters.GetVariantNames() == ["body", "solved"] and characters.GetVariantSelection() == "solved"
    assert take.GetChild("Body").IsActive() and not take.GetChild("Retarget_body").IsActive()
    assert take.GetChild("Markers").IsActive()
    characters.SetVariantSelection("body")
    assert not take.GetChild("Body").IsActive() and take.GetChild("Retarget_body").IsActive()
    assert take.GetChild("Markers").IsActive()  # the observations stay in every variant
    again = run_take(demo_c3d, tmp_path, load_config(), rigs=["body"], garment="none")
    assert _statuses(again)["retarget"] == "up to date"
    plain = run_take(demo_c3d, tmp_path, load_config(), garment="none")  # no rigs: no variant set
    from pxr import Sdf

    spec = Sdf.Layer.OpenAsAnonymous(plain["root_layer"]).GetPrimAtPath("/Take")  # the file, not the registry's copy
    assert spec is None or "character" not in spec.variantSets
