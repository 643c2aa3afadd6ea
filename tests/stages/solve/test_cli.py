"""`pipeline train` and `pipeline eval` end to end on tiny settings; bench/solve.py for 2 frames."""

from __future__ import annotations

import importlib.util
import json

import pytest
from testdata import shared_file

from pipeline.app.cli import main


def _json_of(out: str):
    """The JSON document printed last (Warp may print module-load lines before it)."""
    return json.loads(out[out.index("{\n"):] if not out.startswith("{") else out)


def test_train_synthetic_then_resume(tmp_path, capsys):
    """Train a tiny model from synthetic data, write weights and a checkpoint, resume without work."""
    out = tmp_path / "w.pt"
    args = ["train", "--synthetic", "64", "--steps", "3,2", "--width", "16", "--batch-size", "8", "--out", str(out), "--quiet", "--json"]
    assert main(args) == 0
    summary = _json_of(capsys.readouterr().out)
    assert out.exists() and (tmp_path / "w.pt.ckpt").exists()
    assert set(summary["final_losses"]) >= {"surface", "unpose", "dae", "beta", "phi", "joints"}
    assert summary["config"]["weights"]["beta"] == 0.1  # the paper's lambda_2
    assert main(args + ["--resume"]) == 0
    capsys.readouterr()
    other = [a if a != str(out) else str(tmp_path / "w2.pt") for a in args]
    assert main(other + ["--loss-weight", "beta=0.02"]) == 0
    assert _json_of(capsys.readouterr().out)["config"]["weights"]["beta"] == 0.02
    from stages.solve.weights import load_solver

    _, info = load_solver(out)
    assert info.spec.width == 16 and info.spec.cascade_count == 2


def test_train_refuses_bad_requests(tmp_path, capsys):
    """Exit 2 with one line for no data, an unknown marker set or a held-out BVH motion."""
    out = str(tmp_path / "w.pt")
    assert main(["train", "--out", out]) == 2
    assert main(["train", "--synthetic", "8", "--marker-set", "vicon99", "--out", out]) == 2
    assert main(["train", "--synthetic", "8", "--bvh", "x/cmu_131_03.bvh", "--out", out]) == 2
    assert main(["train", "--synthetic", "8", "--pose-takes", "x/cmu_131_03.c3d", "--out", out]) == 2
    assert main(["train", "x.c3d", "--pose-takes", "y.c3d", "--out", out]) == 2
    assert main(["train", "--synthetic", "8", "--loss-weight", "shape=0.1", "--out", out]) == 2
    assert main(["train", "--synthetic", "8", "--pose-noise", "0.1", "--out", out]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 7 and "held out" in err[2] and "held out" in err[3] and "--synthetic" in err[4]
    assert "shape=0.1" in err[5] and "beta" in err[5] and "--augment-poses" in err[6]


@pytest.mark.shared
def test_eval_prints_paper_rows(shipped_weights, capsys):
    """Print Table 2 rows beside the paper's numbers (the 67 MoSh markers: the shipped mosh model)
    and a real-take residual row (a Plug-in Gait take: the superset model)."""
    motion = shared_file("bvh/cmu_131_03.bvh")  # skip, as before, when the BVH corpus is absent too
    take = shared_file("c3d/pig_tennis_serve.c3d")
    assert main(["eval", str(take), "--frames", "8", "--refine", "0", "--bvh", str(motion), "--take-frames", "20", "--quiet"]) == 0
    out = capsys.readouterr().out
    # the same motion as a take, solved by the default solve: feed-forward rows at four drop rates
    assert "Synthetic takes" in out and out.count("default solve (feed-forward)") == 4
    assert "22.7" in out and "41.5" in out and "pig_tennis_serve" in out
    assert "weights solve_deepmurf_mosh.pt" in out and "solve_deepmurf_superset.pt" in out
    # the shipped mosh model is trained on mirrored poses: averaged rows and the plain row
    assert "Psi_1 + mirror avg." in out and "\npreprocessing + DAE + DeepMurf + Psi_1   " in out


@pytest.mark.shared
def test_bench_runs_for_two_frames(shipped_weights, capsys):
    """Run bench/solve.py on 2 frames and print its table."""
    from testdata import REPO_ROOT

    spec = importlib.util.spec_from_file_location("bench_solve", REPO_ROOT / "bench" / "solve.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    code = bench.main(["--frames", "2", "--refine", "2", "--baseline-frames", "1", "--baseline-steps", "2", "--json"])
    out = capsys.readouterr().out
    if code == 0:
        result = _json_of(out)
        assert result["frames"] == 2 and result["feedforward_fps_batch256"] > 0
    else:
        assert code == 1  # refused an implausible result rather than printing it
