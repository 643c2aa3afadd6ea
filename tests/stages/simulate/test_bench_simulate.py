"""bench/simulate.py runs end to end (tiny sizes, no Newton; no timing is checked)."""

import re

import pytest


def test_bench_simulate_smoke(tmp_path, capsys, shared_path):
    """Run the benchmark for 2 frames of a small T-shirt: a table row with numbers, the garment built then cached."""
    from bench import simulate

    shared_path("bvh/cmu_131_01.bvh")
    args = ["--seconds", str(1 / 30), "--vertices", "300", "--skip-newton", "--garment-cache", str(tmp_path)]
    assert simulate.main(args) == 0
    out = capsys.readouterr().out
    assert "built in" in out
    row = next(line for line in out.splitlines() if line.startswith("ours (XPBD"))
    numbers = [float(v) for v in re.findall(r"\d+\.\d+", row)]
    assert len(numbers) == 5 and numbers[0] > 0  # ms/frame, penetration mean / peak, strain mean / max
    assert simulate.main(args) == 0
    assert "read from the cache" in capsys.readouterr().out
    # [simulate] settings for ours from the command line, named in the output; unknown keys refused
    assert simulate.main(args + ["--set", "contact_strain_sweeps=4", "--set", "max_compression=0.5"]) == 0
    assert "ours with contact_strain_sweeps=4, max_compression=0.5" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="no_such_key"):
        simulate.main(args + ["--set", "no_such_key=1"])
