"""Dask worker preload of the batch tests: the first run of one take hangs inside `run_take`.

`hang_take(spec)` (below) names this file in `distributed.worker.preload` and puts the spec in the
Dask config key `pipeline-tests.hang-take`; a LocalCluster's nannies copy the client's config into
every worker process they start (restarts too), and each worker then calls `dask_setup` here. It
wraps `pipeline.app.runner.run_take` in that worker: the first attempt of the named take writes
`pid_dir/<take>.pid` (JSON: the worker's process id and address) and sleeps, so the test can
SIGKILL the worker while the take is running. The note is created with an exclusive link, so
exactly one attempt of the take, over all workers, hangs; the retry runs normally.

Spec: {"take": name, "pid_dir": folder, "delay_s": seconds}. Production code knows nothing of it.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from pathlib import Path

CONFIG_KEY = "pipeline-tests.hang-take"


def hang_take(spec: dict) -> dict:
    """The Dask config (for `dask.config.set`) that makes workers started under it load this file."""
    return {"distributed.worker.preload": [str(Path(__file__).resolve())], CONFIG_KEY: dict(spec)}


def _claim_first_attempt(note: Path, content: str) -> bool:
    """Write `note` unless it exists (atomic over processes: the complete file is linked in place)."""
    note.parent.mkdir(parents=True, exist_ok=True)
    draft = note.with_name(f".{note.name}.{os.getpid()}")
    draft.write_text(content)
    try:
        os.link(draft, note)  # fails if another attempt got there first
        return True
    except FileExistsError:
        return False
    finally:
        with contextlib.suppress(OSError):
            draft.unlink()


def dask_setup(worker) -> None:
    import dask

    spec = dask.config.get(CONFIG_KEY, default=None)
    if not spec:
        return
    from distributed import get_worker

    from pipeline.app import runner
    from pipeline.core.take import Take

    run_take = runner.run_take

    def hanging_run_take(source, out_dir, config, **options):
        if Take.for_source(source, out_dir).name == spec["take"]:
            note = {"pid": os.getpid(), "worker": get_worker().address}
            if _claim_first_attempt(Path(spec["pid_dir"]) / f"{spec['take']}.pid", json.dumps(note)):
                time.sleep(float(spec["delay_s"]))  # killed long before it wakes up
        return run_take(source, out_dir, config, **options)

    runner.run_take = hanging_run_take
