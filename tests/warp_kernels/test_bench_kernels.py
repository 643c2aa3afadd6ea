"""bench/kernels.py runs end to end (tiny sizes; no timing is checked)."""

import json


def test_bench_kernels_smoke(default_model, capsys):
    """Run every benchmark case for 2 frames and print a JSON report with numbers for each."""
    from bench import kernels

    assert kernels.main(["--smoke", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    names = {row["case"].split(" (")[0] for row in report["rows"]}
    assert {"lbs forward", "lbs fwd+bwd", "forward kinematics", "unposing", "patch distance fwd+bwd"} <= names
    assert all(row["warp_fps"] > 0 and row["torch_fps"] > 0 for row in report["rows"])
    assert report["unpose_accuracy_mm"]["exact"][1] < 1.0
