"""Reliability as a user meets it: two runs on one take, exit codes for unwritable paths, one
line on stderr, no debris, no silent folder collisions, flags in any order."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pxr")

from pipeline.app.cli import main  # noqa: E402
from pipeline.app.runner import run_take  # noqa: E402
from pipeline.core.config import load_config  # noqa: E402
from pipeline.core.errors import InputError  # noqa: E402


def _pipeline(*argv: str | Path, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pipeline", *map(str, argv)], capture_output=True, text=True,
                          timeout=timeout)


def test_two_processes_on_one_take_do_not_mix(demo_c3d, tmp_path):
    """Start a full run; a second run on the same take (other frames) started while it works exits 2
    naming the first one's PID; the first finishes alone and a third run finds it up to date."""
    out = tmp_path / "out"
    lock = out / "demo_walk" / ".lock"
    first = subprocess.Popen([sys.executable, "-m", "pipeline", "run", str(demo_c3d), "--out", str(out),
                              "--garment", "none", "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300
        while not lock.exists() and first.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert lock.exists(), "the first run never took the take's lock"
        second = _pipeline("run", demo_c3d, "--out", out, "--garment", "none", "--frames", "1:20")
        stdout, stderr = first.communicate(timeout=900)
    finally:
        if first.poll() is None:
            first.kill()
    assert second.returncode == 2, second.stderr
    assert second.stderr.strip() == (
        f"pipeline run: error: {out / 'demo_walk'}: take is being processed by PID {first.pid}; wait for it to finish")
    assert first.returncode == 0, stderr
    summary = json.loads(stdout)
    assert summary["frames"] == 60
    assert not lock.exists()
    third = _pipeline("run", demo_c3d, "--out", out, "--garment", "none", "--json")
    assert third.returncode == 0, third.stderr
    statuses = {n: st["status"] for n, st in json.loads(third.stdout)["stages"].items()}
    assert statuses == {"ingest": "up to date", "solve": "up to date", "simulate": "off", "retarget": "off"}


def test_a_lock_of_a_dead_run_does_not_block(fake_stages, demo_c3d, tmp_path):
    """A run killed mid-write leaves its lock file and a temporary layer: the next run proceeds and
    removes the temporary file (the kernel released the dead run's lock)."""
    take_dir = tmp_path / "demo_walk"
    take_dir.mkdir()
    (take_dir / ".lock").write_text("999999\n")
    (take_dir / ".garment.abc123.tmp.usdc").write_bytes(b"half a layer")
    summary = run_take(demo_c3d, tmp_path, load_config())
    assert {st["status"] for st in summary["stages"].values()} == {"ran", "off"}
    assert not list(take_dir.glob(".*tmp*")) and not (take_dir / ".lock").exists()


@contextlib.contextmanager
def _read_only(folder: Path):
    """Make `folder` unwritable for this process (root ignores modes: make it immutable instead)."""
    folder.mkdir(parents=True, exist_ok=True)
    if os.geteuid() == 0:
        if shutil.which("chattr") is None or subprocess.run(["chattr", "+i", str(folder)]).returncode != 0:
            pytest.skip("running as root on a file system without chattr +i: cannot make a read-only folder")
        try:
            yield folder
        finally:
            subprocess.run(["chattr", "-i", str(folder)])
    else:
        folder.chmod(0o555)
        try:
            yield folder
        finally:
            folder.chmod(0o755)


def test_unwritable_paths_exit_2_with_one_line(fake_stages, demo_c3d, tmp_path):
    """--out naming a file, and read-only folders for ingest / retarget / report: exit 2, one line."""
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    proc = _pipeline("ingest", demo_c3d, "--out", blocker)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert str(blocker) in proc.stderr

    with _read_only(tmp_path / "locked") as locked:
        proc = _pipeline("ingest", demo_c3d, "--out", locked)
        assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
        assert "cannot write" in proc.stderr

    # a take folder with markers and body layers (the stand-in solve: quick), then made read-only
    take_dir = Path(run_take(demo_c3d, tmp_path / "made", load_config(), garment="none")["directory"])
    with _read_only(take_dir):
        for argv in (("retarget", take_dir, "--rig", "body"), ("report", take_dir)):
            proc = _pipeline(*argv)
            assert proc.returncode == 2, (argv, proc.stderr)
            assert len(proc.stderr.strip().splitlines()) == 1 and str(take_dir) in proc.stderr, (argv, proc.stderr)


def test_stderr_carries_one_line_or_nothing(demo_c3d, tmp_path):
    """A good run prints nothing on stderr (no CUDA warning on a CPU machine); a failing stage and
    a bad garment file print exactly one line."""
    ok = _pipeline("run", demo_c3d, "--out", tmp_path / "ok", "--garment", "none")
    assert ok.returncode == 0 and ok.stderr == "", ok.stderr
    assert "report.html" in ok.stdout  # the summary says where the report is
    broken = tmp_path / "broken.obj"
    broken.write_text("v 0 0 0\nv 1 0 0\nf 1 2 7\n")
    for argv in (("run", demo_c3d, "--out", tmp_path / "ok", "--garment", broken),
                 ("run", demo_c3d, "--out", tmp_path / "ok", "--rig", tmp_path / "missing.bvh")):
        proc = _pipeline(*argv)
        assert proc.returncode == 2 and len(proc.stderr.splitlines()) == 1, proc.stderr


def test_take_names_that_map_to_one_folder_are_kept_apart(fake_stages, demo_c3d, tmp_path):
    """`take 1.c3d` and `take_1.c3d` both map to the folder take_1: the second is refused, naming both."""
    spaced = tmp_path / "take 1.c3d"
    underscored = tmp_path / "take_1.c3d"
    shutil.copy(demo_c3d, spaced)
    shutil.copy(demo_c3d, underscored)
    run_take(spaced, tmp_path / "out", load_config(), garment="none")
    with pytest.raises(InputError, match=r"take_1: holds the take 'take 1.c3d'.*'take_1.c3d'"):
        run_take(underscored, tmp_path / "out", load_config(), garment="none")
    again = run_take(spaced, tmp_path / "out", load_config(), garment="none")  # its own take is fine
    assert again["stages"]["ingest"]["status"] == "up to date"


def test_a_failed_first_run_leaves_no_folder(fake_stages, tmp_path, capsys):
    """A take that fails in ingest on its first run leaves no empty take folder behind."""
    bogus = tmp_path / "notes.c3d"
    bogus.write_text("this is not a capture\n")
    assert main(["run", str(bogus), "--out", str(tmp_path / "out")]) == 2
    assert not (tmp_path / "out" / "notes").exists()


def test_rig_flag_does_not_swallow_the_take(fake_stages, demo_c3d, tmp_path, capsys):
    """`--rig body TAKE` and `--rig body,anny`: the take may come after the flag."""
    status = main(["run", "--rig", "body", str(demo_c3d), "--out", str(tmp_path), "--garment", "none", "--json"])
    captured = capsys.readouterr()
    assert status == 0, captured.err
    assert json.loads(captured.out)["stages"]["retarget"]["layers"] == ["retarget_body.usdc"]


def _box_obj(path: Path, size: float) -> Path:
    """A closed box `size` units across (a stand-in garment file)."""
    corners = [(x, y, z) for x in (0, size) for y in (0, size) for z in (0, size)]
    quads = [(1, 2, 4, 3), (5, 7, 8, 6), (1, 5, 6, 2), (3, 4, 8, 7), (1, 3, 7, 5), (2, 6, 8, 4)]
    path.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in corners) + "".join(f"f {a} {b} {c} {d}\n" for a, b, c, d in quads))
    return path


def test_user_garment_is_checked_before_any_stage(fake_stages, demo_c3d, tmp_path, capsys):
    """A garment of no plausible size fails before ingest, saying which unit was assumed;
    `--garment-units` overrides the guess."""
    out = tmp_path / "out"
    huge = _box_obj(tmp_path / "huge.obj", 5000.0)
    status = main(["run", str(demo_c3d), "--out", str(out), "--garment", str(huge)])
    err = capsys.readouterr().err
    assert status == 2 and len(err.splitlines()) == 1 and "no unit (m, cm, mm, inch)" in err, err
    assert not out.exists()  # nothing ran, nothing was written
    small = _box_obj(tmp_path / "small.obj", 40.0)  # 40 cm would do, 40 mm would not
    status = main(["run", str(demo_c3d), "--out", str(out), "--garment", str(small), "--garment-units", "mm"])
    err = capsys.readouterr().err
    assert status == 2 and "read as mm (--garment-units)" in err, err
    assert not out.exists()
    from stages.simulate.user_garment import check_user_garment

    vertices, _, unit = check_user_garment(small, "cm")
    assert unit == "cm" and np.ptp(vertices, axis=0).max() == pytest.approx(0.4)
    _, _, guessed = check_user_garment(small)
    assert guessed == "cm"  # 40 m is no garment, 40 cm is


def test_version_flag(capsys):
    from pipeline import __version__

    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0 and capsys.readouterr().out.strip() == f"pipeline (mocap-pipeline) {__version__}"


def test_a_take_missing_its_upper_body_is_degraded_not_ok(tmp_path):
    """The real solve on a demo take with only its leg and pelvis markers, one of them 1.4 m off:
    status "degraded", warnings naming the unseen regions and the bad marker, in the summary,
    metrics.json and report.html; stderr stays empty (no numpy warnings)."""
    from pipeline.app.demo import make_demo, write_c3d

    demo = make_demo(fps=60.0, seconds=1.0)
    keep = [i for i, label in enumerate(demo.labels)
            if label[1:] in ("FWT", "BWT", "THI", "KNE", "SHN", "ANK", "HEE", "TOE", "MT5")]
    markers = demo.markers[:, keep].copy()
    labels = tuple(demo.labels[i] for i in keep)
    markers[:, labels.index("LSHN")] += np.array([1.4, 0.0, 0.0])
    source = write_c3d(tmp_path / "legs_only.c3d", markers, labels, demo.fps)
    proc = _pipeline("run", source, "--out", tmp_path / "out", "--garment", "none", "--json")
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["status"] == "degraded", summary
    text = " | ".join(summary["warnings"])
    assert "solve: no marker observed on the head, torso, left arm, right arm" not in text  # torso has FWT/BWT
    assert "no marker observed on the head, left arm, right arm" in text, text
    assert "LSHN" in text, text
    take_dir = tmp_path / "out" / "legs_only"
    run = json.loads((take_dir / "metrics.json").read_text())["run"]
    assert run["status"] == "degraded" and run["warnings"] == summary["warnings"]
    assert "Degraded: solve: no marker observed on the head" in (take_dir / "report.html").read_text()
    from pipeline.core.take import Take

    from pipeline.app.runner import format_summary

    human = format_summary(summary)
    assert "(degraded)" in human and "warning: solve: no marker observed" in human
    assert Take.from_directory(take_dir).read_metrics()["run"]["status"] == "degraded"
