"""Benchmark: `pipeline batch` throughput for 1 vs 2 local workers, and its overhead per take.

    python3 bench/batch.py [--takes N] [--frames START:END] [--workers 1,2] [--garment NAME] [--json]

Takes: N takes cycled from the real ones in ../shared/data/c3d (cmu_85_02, cmu_85_12,
pig_tennis_serve, cmu_135_02; their frames START:END), else copies of the built-in demo walk. In
the same run:
1. serial baseline: `run_take` on every take in this process, one after the other (after one warm-up
   take, untimed, so imports and kernel compiles are not counted); its sum is the work;
2. for each worker count: a fresh LocalCluster (start timed apart), then `run_batch` on the same
   takes twice, each time into a fresh folder (so every stage runs): "cold" (new worker processes:
   their imports and first USD writes included) and "warm" (the same workers again).
Throughput = takes per minute and frames per second of the warm batch (cold in the JSON); overhead
per take = (warm batch time with 1 worker - serial sum) / takes: what Dask and the task wrapper
cost per take; cold start = cold - warm batch time: what new workers cost once. Warp kernels
compiled by the serial run are already in the kernel cache every local worker shares.
Speed-up = serial sum / warm batch time.

Refused (exit 1, no numbers) when a result is implausible: a take failed, a stage did not run, or
a take's frame count differs from the serial run's.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED_C3D = REPO.parent / "shared" / "data" / "c3d"
SHARED_TAKES = ("cmu_85_02", "cmu_85_12", "pig_tennis_serve", "cmu_135_02")


def make_takes(directory: Path, count: int) -> tuple[list[Path], str]:
    """`count` takes with distinct names in `directory`, and where they come from."""
    directory.mkdir(parents=True, exist_ok=True)
    shared = [SHARED_C3D / f"{name}.c3d" for name in SHARED_TAKES if (SHARED_C3D / f"{name}.c3d").is_file()]
    if shared:
        origin = "../shared/data/c3d"
    else:
        from pipeline.app.demo import write_demo_take

        shared = [write_demo_take(directory / "demo", fps=120.0, seconds=2.0)]
        origin = "demo walk (2 s)"
    sources = []
    for i in range(count):
        original = shared[i % len(shared)]
        copy = directory / f"{original.stem}_{i:02d}.c3d"
        shutil.copyfile(original, copy)
        sources.append(copy)
    return sources, origin


def _implausible(records: list[dict], frames: dict[str, int]) -> str:
    for record in records:
        if record["status"] != "ran":
            return f"take {record['take']}: {record['status']} {record.get('error', '')}".strip()
        if "ran" not in record["stages"].values():
            return f"take {record['take']}: no stage ran ({record['stages']})"
        if record.get("frames") != frames[record["take"]]:
            return f"take {record['take']}: {record.get('frames')} frames, the serial run had {frames[record['take']]}"
    return ""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--takes", type=int, default=8, help="number of takes (default 8)")
    parser.add_argument("--frames", default="1:240", help="frame range of every shared take (default 1:240; all = whole takes)")
    parser.add_argument("--workers", default="1,2", help="worker counts to compare (default 1,2)")
    parser.add_argument("--garment", default="none", help="garment for every take (default none: no cloth)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = parser.parse_args(argv)
    worker_counts = [int(w) for w in args.workers.split(",") if w.strip()]

    from pipeline.app.batch import open_client, run_batch
    from pipeline.core.config import Config
    from pipeline.app.runner import run_take

    config = Config()
    work = Path(tempfile.mkdtemp(prefix="bench-batch-"))
    try:
        sources, origin = make_takes(work / "takes", args.takes)
        frames_option = args.frames if origin.startswith("../shared") and args.frames != "all" else None
        options = {"garment": args.garment} | ({"frames": frames_option} if frames_option else {})

        run_take(sources[0], work / "warmup", config, **options)  # imports, kernel caches: not timed
        serial: dict[str, float] = {}
        frames: dict[str, int] = {}
        for source in sources:
            start = time.perf_counter()
            summary = run_take(source, work / "serial", config, **options)
            serial[summary["take"]] = time.perf_counter() - start
            frames[summary["take"]] = int(summary.get("frames") or 0)
        serial_sum = sum(serial.values())
        total_frames = sum(frames.values())

        runs = []
        for count in worker_counts:
            start = time.perf_counter()
            with open_client(None, count) as client:
                cluster_s = time.perf_counter() - start
                passes = {}
                for name in ("cold", "warm"):
                    result = run_batch(sources, work / f"batch_{count}_{name}", config, options=options,
                                       client=client, progress=False)
                    problem = _implausible(result.records, frames)
                    if problem:
                        print(f"bench/batch: refusing to report ({count} workers, {name}): {problem}", file=sys.stderr)
                        return 1
                    passes[name] = result.wall_s
            wall = passes["warm"]
            runs.append({
                "workers": count,
                "cluster_start_s": round(cluster_s, 3),
                "cold_batch_s": round(passes["cold"], 3),
                "batch_s": round(wall, 3),
                "cold_start_s": round(passes["cold"] - wall, 3),
                "takes_per_min": round(60.0 * len(sources) / wall, 2),
                "frames_per_s": round(total_frames / wall, 1),
                "cold_takes_per_min": round(60.0 * len(sources) / passes["cold"], 2),
                "speedup_vs_serial": round(serial_sum / wall, 3),
            })
    finally:
        shutil.rmtree(work, ignore_errors=True)

    one = next((r for r in runs if r["workers"] == 1), None)
    report = {
        "takes": len(sources),
        "origin": origin,
        "frames_total": total_frames,
        "options": options,
        "serial_sum_s": round(serial_sum, 3),
        "serial_takes_per_min": round(60.0 * len(sources) / serial_sum, 2),
        "serial_frames_per_s": round(total_frames / serial_sum, 1),
        "overhead_per_take_s": None if one is None else round((one["batch_s"] - serial_sum) / len(sources), 3),
        "runs": runs,
    }
    if args.json:
        print(json.dumps(report, indent=1))
        return 0
    print(f"{report['takes']} takes from {origin}, {total_frames} frames, options {options}")
    print(f"{'run':<12} {'cluster s':>9} {'cold s':>8} {'batch s':>8} {'takes/min':>10} {'frames/s':>9} {'speed-up':>9}")
    print(f"{'serial':<12} {'-':>9} {'-':>8} {serial_sum:>8.2f} {report['serial_takes_per_min']:>10.1f} "
          f"{report['serial_frames_per_s']:>9.1f} {1.0:>9.2f}")
    for r in runs:
        print(f"{str(r['workers']) + ' worker(s)':<12} {r['cluster_start_s']:>9.2f} {r['cold_batch_s']:>8.2f} {r['batch_s']:>8.2f} "
              f"{r['takes_per_min']:>10.1f} {r['frames_per_s']:>9.1f} {r['speedup_vs_serial']:>9.2f}")
    if report["overhead_per_take_s"] is not None:
        print(f"scheduling overhead per take (warm 1-worker batch - serial sum) / takes: {report['overhead_per_take_s']:.3f} s")
    return 0


if __name__ == "__main__":  # the guard also keeps Dask's spawned workers from re-running the bench
    sys.exit(main())
