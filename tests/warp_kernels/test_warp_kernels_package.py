"""The package surface: cheap import, complete __all__, warm-up."""

import subprocess
import sys

import warp_kernels


def test_import_compiles_nothing():
    """Import without loading Warp or torch (so nothing compiles at import)."""
    code = "import sys, warp_kernels; print('warp' in sys.modules, 'torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


def test_all_names_resolve():
    """Resolve every name of __all__."""
    missing = [name for name in warp_kernels.__all__ if getattr(warp_kernels, name, None) is None]
    assert not missing


def test_warm_up_loads_every_module():
    """Load every differentiable Warp module (float32 and float64) and report the time."""
    import warp as wp

    from warp_kernels import _common

    seconds = warp_kernels.warm_up()
    assert seconds >= 0
    names = [name for name in _common._loaded if name.startswith("warp_kernels.")]
    for concept in ("fk", "lbs", "lbs_body", "unpose", "patch"):
        for scalar in ("float32", "float64"):
            assert any(n.startswith(f"warp_kernels.{concept}.{scalar}") for n in names), (concept, scalar)
    assert all(wp.get_module(n).options["enable_backward"] is not False for n in names)
