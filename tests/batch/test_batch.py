"""`pipeline batch` on real Dask clusters (local processes and a loopback farm) with small takes.

Assertions are on statuses, errors and files, never on times or on the exact list of stages (more
stages land over time: every stage the runner reports must have the expected status).
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import dask
import pytest
from batch.hang_take_preload import hang_take

from pipeline.app.batch import open_client, run_batch
from pipeline.core.config import Config
from pipeline.core.errors import EXIT_INPUT, EXIT_SOME_FAILED

pytestmark = pytest.mark.slow

REPO_ROOT = Path(__file__).resolve().parents[2]


def pipeline_cli(*args: str, env: dict | None = None, timeout: float = 240) -> subprocess.CompletedProcess:
    """`python -m pipeline ARGS` in a subprocess, from the repository root."""
    return subprocess.run(
        [sys.executable, "-m", "pipeline", *args], capture_output=True, text=True, timeout=timeout,
        cwd=REPO_ROOT, env={**os.environ, **(env or {})},
    )


def summary(out_dir: Path) -> dict:
    return json.loads((out_dir / "batch.json").read_text())


def by_take(document: dict) -> dict[str, dict]:
    return {record["take"]: record for record in document["takes"]}


def check_good(record: dict, take_status: str, stage_statuses: set[str]) -> None:
    assert record["status"] == take_status, record
    assert record["error"] == ""
    assert record["stages"], record
    assert "ingest" in record["stages"]
    assert set(record["stages"].values()) <= stage_statuses | {"off"}, record["stages"]
    assert record["frames"] == 120


def check_corrupt(record: dict, takes) -> None:
    assert record["status"] == "failed"
    error = record["error"]
    assert error and "\n" not in error
    assert f"{takes.corrupt}.c3d" in error, error  # the reason names the file
    assert record["attempts"] == 1  # a bad take is never retried


def test_cli_batch_records_failure_and_exits_3(takes, tmp_path):
    """Run 4 takes (one corrupt) on 2 local workers: 3 succeed, the corrupt one fails with one line, exit 3."""
    out = tmp_path / "out"
    done = pipeline_cli("batch", str(takes.directory), "--out", str(out), "--workers", "2", *takes.flags)
    assert done.returncode == EXIT_SOME_FAILED, done.stderr
    document = summary(out)
    assert document["complete"] is True and document["workers"] == 2
    assert document["counts"] == {"ran": 3, "up to date": 0, "failed": 1, "pending": 0}
    flags = dict(zip(takes.flags[::2], takes.flags[1::2])) if len(takes.flags) % 2 == 0 else {}
    if "--frames" in flags:  # config-level flags are recorded too, not only run_take's options
        assert document["config_changes"]["ingest"]["frames"] == flags["--frames"]
    records = by_take(document)
    assert set(records) == set(takes.names)
    for name in takes.good:
        check_good(records[name], "ran", {"ran"})
        assert records[name]["worker"].startswith("tcp://127.0.0.1:")
        assert (out / name / f"{name}.usda").is_file() and (out / name / "markers.usdc").is_file()
    check_corrupt(records[takes.corrupt], takes)
    assert not (out / takes.corrupt / f"{takes.corrupt}.usda").exists()
    assert not (out / takes.corrupt / "report.html").exists()  # no empty report for a take that wrote nothing
    # Both local workers took part (one take per worker at a time, 4 takes).
    assert len({r["worker"] for r in records.values()}) == 2

    with open(out / "batch.csv", newline="") as handle:
        rows = {row["take"]: row for row in csv.DictReader(handle)}
    assert set(rows) == set(takes.names)
    assert rows[takes.corrupt]["status"] == "failed" and rows[takes.corrupt]["error"] == records[takes.corrupt]["error"]
    # The per-stage seconds column is filled with a number (its value is not checked: no timing asserts).
    ingest_seconds = float(rows[takes.good[0]]["wall_s_ingest"])
    assert rows[takes.good[0]]["frames"] == "120" and ingest_seconds >= 0
    for column in ("marker_residual_median_mm", "marker_residual_p95_mm", "garment_penetration", "worker"):
        assert column in rows[takes.good[0]]
    # The human table names the failure too.
    assert takes.corrupt in done.stdout and "1 failed" in done.stdout


def test_rerun_skips_up_to_date_takes_and_config_change_reruns(takes, tmp_path):
    """Re-run a finished batch: good takes are up to date; after a config change they run again."""
    out = tmp_path / "out"
    config = Config()
    with open_client(None, 2) as client:
        first = run_batch(takes.sources, out, config, options=takes.options, client=client, progress=False)
        assert first.counts["ran"] == 3 and first.failed_count == 1
        first_hash = summary(out)["config_hash"]

        again = run_batch(takes.sources, out, config, options=takes.options, client=client, progress=False)
        records = {r["take"]: r for r in again.records}
        for name in takes.good:
            check_good(records[name], "up to date", {"up to date"})
        check_corrupt(records[takes.corrupt], takes)  # a failed take is attempted again, fails again
        assert summary(out)["counts"]["up to date"] == 3

        changed = config.replace("ingest", min_mapped_markers=config.ingest.min_mapped_markers + 1)
        third = run_batch(takes.sources, out, changed, options=takes.options, client=client, progress=False)
        records = {r["take"]: r for r in third.records}
        for name in takes.good:
            check_good(records[name], "ran", {"ran"})
            assert records[name]["stages"]["ingest"] == "ran"
        assert summary(out)["config_hash"] != first_hash


def _kill_first_hooked_worker(pid_dir: Path, killed: list, stop: threading.Event) -> None:
    """Wait for the hanging take to announce its worker, then SIGKILL that worker process."""
    while not stop.is_set():
        notes = sorted(pid_dir.glob("*.pid"))
        if notes:
            note = json.loads(notes[0].read_text())
            os.kill(note["pid"], signal.SIGKILL)
            killed.append(note)
            return
        time.sleep(0.05)


def _run_with_kill(takes, tmp_path, retries: int):
    victim = takes.good[1]
    pid_dir = tmp_path / "pids"
    killed: list = []
    stop = threading.Event()
    killer = threading.Thread(target=_kill_first_hooked_worker, args=(pid_dir, killed, stop), daemon=True)
    killer.start()
    try:
        # Every worker of run_batch's LocalCluster loads the test's preload: the victim's first
        # attempt sleeps inside run_take (long: it is killed well before waking up).
        with dask.config.set(hang_take({"take": victim, "pid_dir": str(pid_dir), "delay_s": 120})):
            result = run_batch(
                takes.sources[:3], tmp_path / "out", Config(), options=takes.options, workers=2, retries=retries,
                progress=False,
            )
    finally:
        stop.set()
        killer.join(5)
    assert len(killed) == 1, "the hanging take never started"
    return victim, killed[0], {r["take"]: r for r in result.records}, result


def test_killed_worker_take_is_retried_and_completes(takes, tmp_path):
    """SIGKILL the worker running a take: the take is resubmitted to another worker and completes."""
    victim, killed, records, result = _run_with_kill(takes, tmp_path, retries=2)
    assert result.failed_count == 0
    record = records[victim]
    check_good(record, "ran", {"ran"})
    assert record["attempts"] == 2
    assert record["worker"] != killed["worker"]  # the dead process's address is gone for good
    for name in takes.good:
        if name != victim:
            check_good(records[name], "ran", {"ran"})
            assert records[name]["attempts"] == 1  # a death only costs the take that was running
    assert (tmp_path / "out" / victim / f"{victim}.usda").is_file()


def test_killed_worker_without_retries_fails_the_take(takes, tmp_path):
    """With --retries 0 a take whose worker died is recorded as failed; the others still finish."""
    victim, killed, records, result = _run_with_kill(takes, tmp_path, retries=0)
    assert records[victim]["status"] == "failed"
    assert "worker died" in records[victim]["error"] and records[victim]["attempts"] == 1
    # recorded, though its worker never reported: which worker it died on
    assert records[victim]["worker"] == killed["worker"]
    assert result.failed_count == 1
    for name in takes.good:
        if name != victim:
            check_good(records[name], "ran", {"ran"})


def test_cli_batch_on_external_scheduler(takes, tmp_path, external_cluster):
    """Submit with --scheduler to `dask scheduler` + `dask worker` processes on loopback."""
    from distributed import Client

    out = tmp_path / "out"
    done = pipeline_cli("batch", str(takes.directory), "--out", str(out), "--scheduler", external_cluster, *takes.flags)
    assert done.returncode == EXIT_SOME_FAILED, done.stderr
    document = summary(out)
    assert document["scheduler"] == external_cluster and document["workers"] == 2
    records = by_take(document)
    with Client(external_cluster, timeout="30s", set_as_default=False) as client:
        farm_workers = set(client.scheduler_info(n_workers=-1)["workers"])
    for name in takes.good:
        check_good(records[name], "ran", {"ran"})
        assert records[name]["worker"] in farm_workers
    check_corrupt(records[takes.corrupt], takes)


@pytest.mark.parametrize("args, needle", [
    (["/nonexistent/takes"], "no such file or folder"),
    (["/nonexistent/*.c3d"], "matches no"),
    (["{takes}", "--only", "nosuchstage"], "unknown stage"),
    (["{takes}", "--workers", "-1"], "--workers"),
    (["{takes}", "--scheduler", "nohost"], "not a scheduler address"),
    (["{takes}", "--scheduler", "tcp://127.0.0.1:1"], "cannot reach the Dask scheduler"),
])
def test_cli_bad_input_exits_2(takes, tmp_path, args, needle):
    """Reject bad inputs and flags with one line and exit 2, before any cluster starts."""
    args = [a.replace("{takes}", str(takes.directory)) for a in args]
    done = pipeline_cli("batch", *args, "--out", str(tmp_path / "out"), timeout=60)
    assert done.returncode == EXIT_INPUT, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], done.stderr
    assert not (tmp_path / "out" / "batch.json").exists()
    assert "Traceback" not in done.stderr
