"""The retarget stage on a take (body layer in, one layer per rig out) and its command-line handler."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from pipeline.core.body import DEFAULT_MODEL_PATH, load_body_model
from pipeline.app.cli import add_common_options
from pipeline.core.config import Config, load_config
from pipeline.core.errors import InputError
from pipeline.core.rig.bvh import read_bvh
from pipeline.core.rig.smpl_from_bvh import bvh_to_body_motion, smpl_translation
from pipeline.core.take import Take
from stages.retarget import run
from pipeline.app.cli.retarget import register
from usd_out.validate import validate_layer
from testdata import shared_file as shared



def cli(argv: list[str], capsys) -> tuple[int, str]:
    """Parse and run `pipeline retarget ...` as the CLI does (InputError -> exit 2)."""
    parser = argparse.ArgumentParser(prog="pipeline")
    register(parser.add_subparsers(dest="command", required=True), add_common_options)
    args = parser.parse_args(["retarget", *argv])
    try:
        status = args.handler(args, load_config(None, []))
    except InputError as err:
        return 2, str(err)
    return status, capsys.readouterr().out


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """A take folder with a body layer holding 120 frames of CMU 131_01 on the default body."""
    if not DEFAULT_MODEL_PATH.is_file():
        pytest.skip("needs pipeline/assets/body_default.npz (not built yet)")
    from usd_out.body import SolvedBody, write_body_layer
    from usd_out.stage import Provenance

    model = load_body_model("default")
    motion = bvh_to_body_motion(shared("bvh/cmu_131_01.bvh"), model).frames(0, 120)
    take = Take.from_directory(tmp_path_factory.mktemp("takes") / "cmu_131_01")
    result = SolvedBody(
        betas=np.zeros(10), local_rotations=motion.local_rotations, translation=smpl_translation(motion),
        fps=motion.fps, frame_numbers=np.arange(1, motion.frame_count + 1),
    )
    write_body_layer(take.layer("body"), result, Provenance(stage="solve"), model=model)
    return take


def test_stage_writes_one_valid_layer_per_rig_and_metrics(take):
    """Run the stage for the Anny rig, the body itself and a BVH skeleton; check layers and metrics."""
    bvh_rig = str(shared("bvh/cmu_131_02.bvh"))
    config = Config().replace("retarget", rigs=["anny", "body", bvh_rig])
    layers = run(take, config)
    assert [p.name for p in layers] == ["retarget_anny.usdc", "retarget_body.usdc", "retarget_cmu_131_02.usdc"]
    for layer in layers:
        assert validate_layer(layer) == []
    metrics = take.read_metrics()["retarget"]
    assert set(metrics) == {"anny", "body", "cmu_131_02"}
    for name, m in metrics.items():
        assert m["mapped_joints"] == 24 and m["frames"] == 120
        assert m["direction_error_deg"] < 2.0
        skating = m["foot_skating_mm_per_frame"]
        assert skating["after"] <= skating["before"]
    assert metrics["anny"]["rig_joints"] == 104


def test_cli_retargets_a_take_and_a_motion_file_with_bvh_export(take, tmp_path, capsys):
    """Run `pipeline retarget` on the take folder and on a BVH motion, exporting BVH."""
    status, out = cli([str(take.directory), "--rig", "anny", "--export", "bvh", "--json"], capsys)
    assert status == 0
    summary = json.loads(out)
    assert summary["anny"]["exports"] == ["retarget_anny.bvh"]
    assert read_bvh(take.directory / "retarget_anny.bvh").joint_count == 104
    status, out = cli([str(shared("bvh/cmu_131_03.bvh")), "--rig", "body", "--out", str(tmp_path), "--no-clean-feet"], capsys)
    assert status == 0 and "body" in out
    assert validate_layer(tmp_path / "retarget_body.usdc") == []


def test_cli_bad_inputs_exit_2_with_one_line(tmp_path, capsys):
    """Exit 2 for an unmappable rig (listing missing joints), a take without body, no rig at all."""
    robot = tmp_path / "robot.bvh"
    robot.write_text(
        "HIERARCHY\nROOT Base\n{\nOFFSET 0 0 0\nCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
        "JOINT Arm\n{\nOFFSET 0 50 0\nCHANNELS 3 Zrotation Xrotation Yrotation\nEnd Site\n{\nOFFSET 0 50 0\n}\n}\n}\n"
        "MOTION\nFrames: 1\nFrame Time: 0.1\n0 0 0 0 0 0 0 0 0\n"
    )
    motion = shared("bvh/cmu_131_01.bvh")
    status, message = cli([str(motion), "--rig", str(robot), "--out", str(tmp_path / "o")], capsys)
    assert status == 2 and "robot.bvh: only" in message and "left_knee" in message and "\n" not in message
    empty = tmp_path / "empty_take"
    empty.mkdir()
    status, message = cli([str(empty), "--rig", "anny"], capsys)
    assert status == 2 and "body.usdc: missing; run the solve stage first" in message
    status, message = cli([str(motion)], capsys)
    assert status == 2 and "no rig given" in message
    status, message = cli([str(motion), "--rig", "nosuchrig"], capsys)
    assert status == 2 and "unknown rig" in message
