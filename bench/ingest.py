"""Benchmark: the ingest stage (read + normalise + write) against the raw ezc3d read.

    python3 bench/ingest.py [--file PATH] [--repeat N] [--json]

Default take: ../shared/data/c3d/cmu_135_02.c3d (5202 frames). Both are timed in the same run,
best of N; the goal is a stage that costs at most 2x the raw read. The result is refused (exit 1,
no numbers) when the stage's output is implausible: wrong frame count, no markers, the head not
1.2-2.2 m above the feet in the first frame.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_TAKE = REPO.parent / "shared" / "data" / "c3d" / "cmu_135_02.c3d"
GOAL_RATIO = 2.0


def _best(fn, repeat: int) -> tuple[float, object]:
    best, value = float("inf"), None
    for _ in range(repeat):
        start = time.perf_counter()
        value = fn()
        best = min(best, time.perf_counter() - start)
    return best, value


def _plausible(markers, expected_frames: int) -> str:
    """Empty when the stage output looks right, else why not."""
    if markers.frame_count != expected_frames:
        return f"{markers.frame_count} frames written, the file has {expected_frames}"
    if markers.marker_count == 0 or not markers.valid.any():
        return "no valid markers"
    head = [i for i, l in enumerate(markers.labels) if l in ("LFHD", "RFHD", "LBHD", "RBHD")]
    feet = [i for i, l in enumerate(markers.labels) if l in ("LHEE", "RHEE", "LTOE", "RTOE")]
    if head and feet:
        height = markers.positions[0, head, 1].mean() - markers.positions[0, feet, 1].min()
        if not 1.2 <= height <= 2.2:
            return f"head {height:.2f} m above the feet in frame 0"
    return ""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--file", type=Path, default=DEFAULT_TAKE, help="C3D take (default cmu_135_02)")
    parser.add_argument("--repeat", type=int, default=5, help="runs of each, best taken")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = parser.parse_args(argv)
    if not args.file.is_file():
        print(f"bench/ingest: {args.file} not found (needs ../shared/data)", file=sys.stderr)
        return 2

    import ezc3d

    from pipeline.core.config import load_config
    from pipeline.core.take import Take
    from stages.ingest import normalise, read_c3d, read_recording, run, write_result
    from stages.ingest.stage import IngestResult, provenance_for
    from usd_out.markers import read_markers_layer

    config = load_config()
    path = str(args.file)
    repeat = max(args.repeat, 1)
    with tempfile.TemporaryDirectory() as tmp:
        take = Take.for_source(args.file, tmp)
        run(take, config)  # warm-up: imports, USD plugins, caches
        ezc3d.c3d(path)
        raw_s, raw = _best(lambda: ezc3d.c3d(path), repeat)
        frame_count = int(raw["data"]["points"].shape[2])
        stage_s, [layer] = _best(lambda: run(take, config), repeat)
        read_s, recording = _best(lambda: read_recording(path), repeat)
        norm_s, (markers, report) = _best(lambda: normalise(recording, config.ingest, config.markers), repeat)
        provenance = provenance_for(take, config)
        write_s, _ = _best(lambda: write_result(take, IngestResult(markers, report), config, provenance), repeat)
        numpy_s, _ = _best(lambda: read_c3d(path, prefer="numpy"), repeat)
        problem = _plausible(read_markers_layer(layer), frame_count)
    if problem:
        print(f"bench/ingest: implausible result, no numbers printed: {problem}", file=sys.stderr)
        return 1

    rows = [
        ("raw ezc3d read", raw_s),
        ("stage: read + normalise + write", stage_s),
        ("  read (check + ezc3d)", read_s),
        ("  normalise", norm_s),
        ("  write layer + metrics", write_s),
        ("(numpy fallback read, reference)", numpy_s),
    ]
    result = {
        "file": path,
        "frames": frame_count,
        "markers": markers.marker_count,
        "repeat": repeat,
        "seconds": {name.strip(" ()"): round(t, 6) for name, t in rows},
        "frames_per_second": {name.strip(" ()"): round(frame_count / t, 1) for name, t in rows},
        "ratio_stage_to_raw": round(stage_s / raw_s, 3),
        "goal_ratio": GOAL_RATIO,
    }
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    print(f"ingest benchmark: {Path(path).name}, {frame_count} frames x {markers.marker_count} markers, best of {repeat}")
    print(f"{'':34} {'seconds':>9} {'frames/s':>11}")
    for name, t in rows:
        print(f"{name:34} {t:9.4f} {frame_count / t:11.0f}")
    print(f"stage / raw read: {stage_s / raw_s:.2f}x (goal <= {GOAL_RATIO:g}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
