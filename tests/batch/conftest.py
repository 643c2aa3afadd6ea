"""Fixtures for the batch tests: small takes, a loopback Dask cluster started as separate processes.

Takes: three good ones (120 frames each) and a corrupt C3D. Real takes from ../shared/data (their
first 120 frames) when the folder is there, else copies of the built-in demo walk (1 s at 120 Hz),
so the tests also run on a bare checkout. The corrupt take is the first 3000 bytes of a good one: a
C3D header whose parameter section is cut off.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
from testdata import SHARED_DATA

SHARED_C3D = SHARED_DATA / "c3d"
SHARED_TAKES = ("cmu_85_02", "cmu_85_12", "pig_tennis_serve")
CORRUPT_NAME = "broken_take"


@dataclass(frozen=True)
class TakeSet:
    """A folder of takes and the `run_take` options (and CLI flags) that keep them short."""

    directory: Path
    good: tuple[str, ...]
    corrupt: str
    options: dict
    flags: tuple[str, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return (*self.good, self.corrupt)

    @property
    def sources(self) -> list[Path]:
        return [self.directory / f"{name}.c3d" for name in self.names]


def make_takes(directory: Path) -> TakeSet:
    directory.mkdir(parents=True, exist_ok=True)
    shared = [SHARED_C3D / f"{name}.c3d" for name in SHARED_TAKES]
    if all(p.is_file() for p in shared):
        for path in shared:
            (directory / path.name).symlink_to(path.resolve())
        good, frames = SHARED_TAKES, "1:120"
    else:
        demo = pytest.importorskip(
            "pipeline.app.demo", reason=f"needs ../shared/data/c3d ({SHARED_C3D} absent) or pipeline.app.demo"
        )
        first = demo.write_demo_take(directory / "demo", fps=120.0, seconds=1.0)
        good, frames = ("walk_a", "walk_b", "walk_c"), None
        for name in good:
            shutil.copyfile(first, directory / f"{name}.c3d")
        shutil.rmtree(directory / "demo")
    (directory / f"{CORRUPT_NAME}.c3d").write_bytes((directory / f"{good[0]}.c3d").read_bytes()[:3000])
    # These tests are about scheduling: every take short, no cloth.
    options = {"garment": "none"} | ({"frames": frames} if frames else {})
    flags = ("--garment", "none") + (("--frames", frames) if frames else ())
    return TakeSet(directory, good, CORRUPT_NAME, options, flags)


@pytest.fixture(scope="module")
def takes(tmp_path_factory) -> TakeSet:
    return make_takes(tmp_path_factory.mktemp("takes"))


def _stop(process: subprocess.Popen) -> None:
    """Stop a process group we started: SIGTERM, then SIGKILL after 15 s."""
    if process.poll() is not None:
        return
    os.killpg(process.pid, signal.SIGTERM)
    try:
        process.wait(15)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait(15)


@pytest.fixture
def external_cluster(tmp_path):
    """`dask scheduler` + `dask worker --nworkers 2 --nthreads 1` as separate processes on 127.0.0.1.

    Ports are chosen by the scheduler (port 0) and published in a scheduler file, so there is no
    race for a free port. Yields the scheduler address; both process groups are stopped afterwards.
    """
    dask_cli = shutil.which("dask") or pytest.skip("the `dask` command line is not installed")
    scheduler_file = tmp_path / "scheduler.json"
    logs = tmp_path / "logs"
    logs.mkdir()
    common = dict(cwd=tmp_path, start_new_session=True, stdin=subprocess.DEVNULL)
    scheduler = subprocess.Popen(
        [dask_cli, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
         "--scheduler-file", str(scheduler_file)],
        stdout=open(logs / "scheduler.out", "w"), stderr=subprocess.STDOUT, **common,
    )
    processes = [scheduler]
    try:
        deadline = time.monotonic() + 60
        while not scheduler_file.is_file() and time.monotonic() < deadline:
            if scheduler.poll() is not None:
                pytest.fail(f"dask scheduler exited: {(logs / 'scheduler.out').read_text()[-2000:]}")
            time.sleep(0.1)
        address = json.loads(scheduler_file.read_text())["address"]
        workers = subprocess.Popen(
            [dask_cli, "worker", address, "--nworkers", "2", "--nthreads", "1", "--host", "127.0.0.1",
             "--no-dashboard", "--local-directory", str(tmp_path / "scratch")],
            stdout=open(logs / "worker.out", "w"), stderr=subprocess.STDOUT, **common,
        )
        processes.append(workers)
        from distributed import Client

        with Client(address, timeout="30s", set_as_default=False) as client:
            client.wait_for_workers(2, timeout=90)
        yield address
    finally:
        for process in reversed(processes):
            _stop(process)
