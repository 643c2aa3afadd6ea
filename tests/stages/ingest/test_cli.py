"""`pipeline ingest` as users run it (subprocess): exit codes, summaries, one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from pipeline.core.markers import SET_LABELS

REPO_ROOT = Path(__file__).resolve().parents[3]


def ingest(*args: str | Path, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "pipeline", "ingest", *map(str, args)],
        capture_output=True, text=True, timeout=timeout, cwd=REPO_ROOT,
    )


def assert_clean_input_error(result: subprocess.CompletedProcess, source: Path, out: Path) -> str:
    """Exit 2, exactly one stderr line naming the file, nothing left in the output folder."""
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("pipeline ingest: error: ") and str(source) in lines[0]
    assert "Traceback" not in result.stderr and result.stdout == ""
    leftovers = [p for p in out.rglob("*") if p.is_file()] if out.exists() else []
    assert leftovers == [], leftovers
    return lines[0]


def test_json_summary_and_layer(synthetic_c3d, tmp_path):
    """Print a JSON summary with the counts and write the layer it names; exit 0."""
    source = synthetic_c3d(extra_labels=["*50", "Sam:WAND"], nan_gaps=[(3, 0), (4, 0)])
    out = tmp_path / "out"
    result = ingest(source, "--out", out, "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert Path(summary["layer"]) == out / "synthetic" / "markers.usdc" and Path(summary["layer"]).is_file()
    assert summary["frame_count"] == 120 and summary["rate_hz"] == 100.0 and summary["marker_set"] == "cmu41"
    assert summary["matched_count"] == 41 and summary["unknown"] == ["Sam:WAND"] and summary["ignored_count"] == 1
    assert summary["markers"]["LFHD"]["longest_gap_frames"] == 2
    assert summary["up_axis"] == "+z" and summary["up_axis_how"] == "detected"
    assert (out / "synthetic" / "metrics.json").is_file()


def test_human_summary_and_flags(synthetic_c3d, tmp_path):
    """Print the human summary (frames, rate, set, labels, missing, longest gap); flags take effect."""
    source = synthetic_c3d(frame_count=200, nan_gaps=[(10, 5), (11, 5)])  # T10, frames 11-12
    out = tmp_path / "out"
    result = ingest(source, "--out", out, "--frames", "5:104", "--rate-out", "50", "--up", "z",
                    "--marker-set", "mosh", "--subject", "Sam")
    assert result.returncode == 0, result.stderr
    text = result.stdout
    for expected in ("frames      50 (3..52) at 50 Hz", "file: 100 Hz", "up axis     +z (given",
                     "marker set  mosh (given), subject Sam", "labels      39 matched, 2 unknown, 0 ignored",
                     # CMU's lateral shin markers are not MoSh's front-of-tibia SHIN
                     "unknown     Sam:LSHN, Sam:RSHN",
                     "longest gap 1 frames (0.020 s, T10)", "38 of 39 markers have no gap"):
        assert expected in text, text
    quiet = ingest(source, "--out", out, "--quiet")
    assert quiet.returncode == 0 and quiet.stdout == "" and quiet.stderr == ""


def _truncated(source: Path, fraction: float) -> Path:
    data = source.read_bytes()
    path = source.with_name(f"cut{int(fraction * 100)}.c3d")
    path.write_bytes(data[: int(len(data) * fraction)])
    return path


def _zero_frames(source: Path) -> Path:
    data = bytearray(source.read_bytes())
    data[8:10] = (0).to_bytes(2, "little")  # last frame 0 < first frame 1
    path = source.with_name("zero_frames.c3d")
    path.write_bytes(bytes(data))
    return path


def test_bad_inputs_exit_2_with_one_line(synthetic_c3d, tmp_path):
    """Each bad input: exit 2, one line naming the file and the problem, no partial layer."""
    good = synthetic_c3d("good.c3d")
    text = tmp_path / "notes.c3d"
    text.write_text("these are not markers\n" * 50)
    empty = tmp_path / "empty.c3d"
    empty.write_bytes(b"")
    clusters = synthetic_c3d("clusters.c3d", labels=[f"Cluster_Marker{i}" for i in range(12)])
    all_missing = synthetic_c3d("all_missing.c3d", frame_count=10,
                                nan_gaps=[(f, m) for f in range(10) for m in range(41)])
    two = synthetic_c3d("two.c3d", labels=[f"Ann:{l}" for l in SET_LABELS["cmu41"]] + [f"Bob:{l}" for l in SET_LABELS["cmu41"]])
    folder = tmp_path / "a_folder.c3d"
    folder.mkdir()
    cases = [
        (text, "not a C3D"),
        (empty, "empty file"),
        (_truncated(good, 0.6), "truncated"),
        (_truncated(good, 0.05), "truncated"),
        (_zero_frames(good), "zero frames"),
        (clusters, "no marker label maps"),
        (all_missing, "every marker is missing"),
        (two, "choose one with --subject"),
        (tmp_path / "does_not_exist.c3d", "no such take file"),
        (folder, "folder"),
    ]
    for i, (source, problem) in enumerate(cases):
        out = tmp_path / f"out{i}"
        line = assert_clean_input_error(ingest(source, "--out", out), source, out)
        assert problem in line, line
    line = assert_clean_input_error(ingest(clusters, "--out", tmp_path / "o", "--json"), clusters, tmp_path / "o")
    assert "Cluster_Marker0" in line


def test_bad_flags_exit_2(synthetic_c3d, tmp_path):
    """Reject a bad --up, --marker-set, --frames and --rate-out with one line and exit 2."""
    source = synthetic_c3d()
    for flags, problem in ((["--up", "sideways"], "--up"), (["--marker-set", "nope"], "unknown marker set"),
                           (["--frames", "9:1"], "--frames"), (["--rate-out", "-5"], "--rate-out")):
        result = ingest(source, "--out", tmp_path / "o", *flags)
        assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1, result.stderr
        assert problem in result.stderr
    assert not (tmp_path / "o").exists() or not any(p.is_file() for p in (tmp_path / "o").rglob("*"))


def test_optitrack_is_refused_with_its_labels(real_c3d, tmp_path):
    """Refuse the OptiTrack cluster take (no label maps) with exit 2 and its first labels."""
    source = real_c3d("optitrack_walking.c3d")
    line = assert_clean_input_error(ingest(source, "--out", tmp_path / "out"), source, tmp_path / "out")
    assert "Foot_Marker1" in line


def test_real_truncated_file_is_refused(real_c3d, tmp_path):
    """Refuse a truncated copy of a real take (ezc3d alone would return fewer frames silently)."""
    source = tmp_path / "cmu_cut.c3d"
    data = real_c3d("cmu_85_02.c3d").read_bytes()
    source.write_bytes(data[: len(data) - 1000])
    line = assert_clean_input_error(ingest(source, "--out", tmp_path / "out"), source, tmp_path / "out")
    assert "truncated" in line and "808 of 810 frames" in line  # 1000 bytes = 1.5 frames of 656


def test_failed_run_keeps_an_earlier_layer(synthetic_c3d, tmp_path):
    """Leave a complete earlier layer untouched when a later run with bad flags fails."""
    source = synthetic_c3d()
    out = tmp_path / "out"
    assert ingest(source, "--out", out, "--quiet").returncode == 0
    layer = out / "synthetic" / "markers.usdc"
    before = layer.read_bytes()
    assert ingest(source, "--out", out, "--frames", "900:950").returncode == 2
    assert layer.read_bytes() == before
    # the layer, its metrics and the root layer composing it (as `pipeline run --only ingest`)
    assert sorted(p.name for p in layer.parent.iterdir()) == ["markers.usdc", "metrics.json", "synthetic.usda"]
    assert np.frombuffer(before[:8], dtype=np.uint8).tobytes() == b"PXR-USDC"
