"""Blender as the separate program it is: its own virtual environment with the `bpy` wheel.

`bpy` 5.0 needs Python 3.11 exactly and pins numpy < 2, so it never enters the project's own
environment. `blender_python()` returns the interpreter of a cached venv (created on first use,
~1 GB, a few minutes: `python3.11 -m venv ~/.cache/pipeline-dcc/venv && venv/bin/python -m pip
install "bpy==5.0.*"`), and `run_blender_script` runs a script there as a subprocess and returns
the JSON object it prints after the `BLENDER_JSON ` marker.

Environment:
    PIPELINE_DCC_VENV   the venv folder (default ~/.cache/pipeline-dcc/venv)
    PIPELINE_SKIP_DCC=1 skip the Blender tests (e.g. offline); they never skip silently in CI
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

BPY_REQUIREMENT = "bpy==5.0.*"
DEFAULT_VENV = Path.home() / ".cache" / "pipeline-dcc" / "venv"
_MARKER = "BLENDER_JSON "
_INSTALL_TIMEOUT_S = 1800


def venv_dir() -> Path:
    return Path(os.environ.get("PIPELINE_DCC_VENV", DEFAULT_VENV)).expanduser()


def _python_of(venv: Path) -> Path:
    return venv / "bin" / "python"


def _has_bpy(python: Path) -> bool:
    if not python.exists():
        return False
    probe = subprocess.run(
        [str(python), "-c", "import bpy, sys; sys.exit(0 if bpy.app.version[:2] == (5, 0) else 3)"],
        capture_output=True, text=True, timeout=300, env=_clean_env(),
    )
    return probe.returncode == 0


def _clean_env() -> dict[str, str]:
    """The environment without the project's Python settings (Blender's venv is its own)."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env.setdefault("PYTHONNOUSERSITE", "1")
    return env


def _base_python() -> str:
    """A Python 3.11 to build the venv from (this interpreter when it is 3.11)."""
    if sys.version_info[:2] == (3, 11):
        return sys.executable
    found = shutil.which("python3.11")
    if found is None:
        raise RuntimeError("bpy 5.0 needs Python 3.11 and none was found (python3.11 on PATH)")
    return found


@contextlib.contextmanager
def _lock(path: Path):
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def create_venv(venv: Path) -> Path:
    """Create the venv with bpy (built beside it and renamed when complete); return its python."""
    partial = venv.with_name(venv.name + ".partial")
    # Said even under pytest's capture: a first run downloads ~1 GB and takes minutes.
    print(f"\n[dcc tests] building the Blender venv once: {venv} ({BPY_REQUIREMENT}, about 1 GB; "
          "PIPELINE_SKIP_DCC=1 skips the Blender tests)", file=sys.__stderr__, flush=True)
    shutil.rmtree(partial, ignore_errors=True)
    subprocess.run([_base_python(), "-m", "venv", str(partial)], check=True, capture_output=True, text=True,
                   env=_clean_env())
    install = subprocess.run(
        [str(_python_of(partial)), "-m", "pip", "install", "--disable-pip-version-check", "-q", BPY_REQUIREMENT],
        capture_output=True, text=True, timeout=_INSTALL_TIMEOUT_S, env=_clean_env(),
    )
    if install.returncode != 0:
        shutil.rmtree(partial, ignore_errors=True)
        tail = " ".join((install.stderr or install.stdout).split())[-400:]
        raise RuntimeError(f"pip install {BPY_REQUIREMENT} failed: {tail}")
    shutil.rmtree(venv, ignore_errors=True)
    partial.rename(venv)
    return _python_of(venv)


def blender_python() -> Path:
    """The Blender venv's interpreter, creating the venv once; skip or fail when impossible."""
    if os.environ.get("PIPELINE_SKIP_DCC") == "1":
        pytest.skip("Blender tests switched off (PIPELINE_SKIP_DCC=1)")
    venv = venv_dir()
    python = _python_of(venv)
    with _lock(venv.with_name(venv.name + ".lock")):
        if _has_bpy(python):
            return python
        try:
            python = create_venv(venv)
        except (RuntimeError, OSError, subprocess.SubprocessError) as err:
            message = f"cannot create the Blender venv {venv} ({err})"
            if os.environ.get("CI"):
                pytest.fail(message)
            pytest.skip(message)
        if not _has_bpy(python):
            pytest.fail(f"{venv}: bpy does not import after installing {BPY_REQUIREMENT}")
    return python


def run_blender_script(script: Path, *args: str, timeout: float = 600) -> dict:
    """Run `script` with Blender's Python; return the JSON it printed after the marker."""
    python = blender_python()
    proc = subprocess.run(
        [str(python), str(script), *args], capture_output=True, text=True, timeout=timeout, env=_clean_env(),
    )
    lines = [line for line in proc.stdout.splitlines() if line.startswith(_MARKER)]
    if proc.returncode != 0 or not lines:
        tail = (proc.stderr or proc.stdout)[-2000:]
        raise AssertionError(f"Blender script {script.name} failed (exit {proc.returncode}):\n{tail}")
    return json.loads(lines[-1][len(_MARKER):])
