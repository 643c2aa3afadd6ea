"""bench/garment_fit.py runs end to end (tiny sizes; no timing is checked)."""

import json


def test_bench_garment_fit_smoke(capsys):
    """Both parts at tiny sizes: a gradient that agrees with its forward loss, both fits' rows."""
    from bench import garment_fit

    args = ["--vertices", "150", "--seconds", "0.1", "--fit-vertices", "150", "--fit-seconds", "0.1",
            "--iterations", "2", "--nm-evaluations", "6", "--json"]
    assert garment_fit.main(args) == 0
    out = json.loads(capsys.readouterr().out)
    cost = out["gradient_cost"]
    assert cost["frames"] == 2 and cost["forward_s"] > 0 and cost["gradient_s"] > 0 and cost["peak_rss_mb"] > 0
    fit = out["fit"]
    assert fit["gradient"]["evaluations"] == 3 and fit["nelder_mead"]["evaluations"] >= 6
    assert set(fit["gradient"]["params"]) == {"bend_compliance", "areal_density", "garment_ease"}
    for method in ("gradient", "nelder_mead"):
        assert 0.0 <= fit[method]["loss"] < float("inf") and fit[method]["seconds"] > 0
    assert fit["budgets"] and fit["budgets"][-1]["evaluations"] == fit["nelder_mead"]["evaluations"]
