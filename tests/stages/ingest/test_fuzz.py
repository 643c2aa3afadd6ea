"""Fuzz the ingest stage with mutated recordings: a valid layer or a clean InputError, nothing else.

Seeded mutations of the real C3D files (when ../shared/data is there) and of synthetic C3D/TRC
takes (always): bit flips, truncation, header field corruption, parameter-section and data
garbage. Each case runs in-process under a time guard and an address-space limit; any other
exception, a hang, or a partial file left behind fails the test with the case's recipe.
"""

from __future__ import annotations

import contextlib
import resource
import signal
import struct
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from pipeline.core.config import load_config
from pipeline.core.errors import InputError
from pipeline.core.take import Take
from stages.ingest import run
from usd_out.markers import read_markers_layer
from usd_out.validate import validate_layer

SEED = 20261213
CASES_PER_KIND = 64
CASE_SECONDS = 30  # guards against hangs, not slowness: generous for a loaded 2-core CI machine
REAL_FILES = ("cmu_85_02.c3d", "pig_tennis_serve_gaps.c3d", "vicon_zerowire_gaps_unlabelled.c3d",
              "qualisys.c3d", "c3dorg_pc_real.c3d", "c3dorg_sgi_int.c3d", "optitrack_walking.c3d")
KINDS = ("bitflip", "truncate", "header", "params", "data")
_HEADER_FIELDS = ((0, 1), (1, 1), (2, 2), (4, 2), (6, 2), (8, 2), (10, 2), (12, 4), (16, 2), (18, 2), (20, 4))


class CaseTimeout(BaseException):
    """A case ran past its time guard (BaseException: no reader's `except Exception` swallows it)."""


@contextlib.contextmanager
def time_guard(seconds: int):
    def expire(signum, frame):
        raise CaseTimeout(f"case still running after {seconds} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


@contextlib.contextmanager
def memory_guard(extra_bytes: int = 4 << 30):
    """Cap the address space a few GiB above the current size: a runaway allocation fails, not the box."""
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    try:
        with open("/proc/self/statm") as handle:
            current = int(handle.read().split()[0]) * resource.getpagesize()
    except OSError:
        yield
        return
    limit = current + extra_bytes if hard == resource.RLIM_INFINITY else min(hard, current + extra_bytes)
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


def _layout(data: bytes) -> tuple[int, int, str]:
    """(parameter section start, point data start, integer byte order) of an unmutated C3D."""
    param_start = (data[0] - 1) * 512
    order = ">" if data[param_start + 3] == 86 else "<"
    data_start = (struct.unpack_from(order + "H", data, 16)[0] - 1) * 512
    return param_start, min(data_start, len(data)), order


def mutate_c3d(rng: np.random.Generator, data: bytes, kind: str) -> tuple[bytes, str]:
    """One mutation of a C3D file and a short recipe of what was done."""
    b = bytearray(data)
    param_start, data_start, order = _layout(data)
    if kind == "bitflip":
        flips = []
        for _ in range(int(rng.integers(1, 33))):
            top = data_start if rng.random() < 0.6 else len(b)
            pos, bit = int(rng.integers(0, max(top, 1))), int(rng.integers(0, 8))
            b[pos] ^= 1 << bit
            flips.append(pos)
        return bytes(b), f"flip bits at {flips[:6]}..."
    if kind == "truncate":
        top = data_start + 2048 if rng.random() < 0.5 else len(b)
        size = int(rng.integers(0, min(top, len(b))))
        return bytes(b[:size]), f"truncate to {size}"
    if kind == "header":
        fields = _HEADER_FIELDS + ((param_start + 2, 1), (param_start + 3, 1))
        offset, size = fields[int(rng.integers(0, len(fields)))]
        if size == 1:
            value = bytes([int(rng.choice([0, 1, 2, 0x50, 84, 85, 86, 0xFF, int(rng.integers(0, 256))]))])
        elif size == 2:
            value = struct.pack(order + "H", int(rng.choice([0, 1, 2, 0x7FFF, 0x8000, 0xFFFF, int(rng.integers(0, 65536))])))
        else:
            number = float(rng.choice([0.0, -1.0, 1.0, np.nan, np.inf, -np.inf, 1e30, -1e-30, float(rng.normal() * 100)]))
            value = struct.pack(order + "f", number)
        b[offset:offset + size] = value
        return bytes(b), f"header bytes {offset}..{offset + size} = {value.hex()}"
    if kind == "params":
        spots = []
        for _ in range(int(rng.integers(1, 9))):
            pos = int(rng.integers(param_start, max(param_start + 1, data_start)))
            b[pos] = int(rng.integers(0, 256))
            spots.append(pos)
        return bytes(b), f"parameter bytes at {spots}"
    count = int(rng.integers(1, 64))
    pos = int(rng.integers(data_start, max(data_start + 1, len(b) - count)))
    b[pos:pos + count] = rng.integers(0, 256, count).astype(np.uint8).tobytes()
    return bytes(b), f"{count} random data bytes at {pos}"


def mutate_text(rng: np.random.Generator, data: bytes) -> tuple[bytes, str]:
    """One mutation of a TRC file: truncation, garbage characters, or a dropped line."""
    choice = int(rng.integers(0, 3))
    if choice == 0:
        size = int(rng.integers(0, len(data)))
        return data[:size], f"truncate to {size}"
    if choice == 1:
        b = bytearray(data)
        spots = [int(rng.integers(0, len(b))) for _ in range(int(rng.integers(1, 9)))]
        for pos in spots:
            b[pos] = int(rng.choice(list(b"\t\n x-e.9Z\x00\xff")))
        return bytes(b), f"garbage at {spots}"
    lines = data.split(b"\n")
    drop = int(rng.integers(0, min(len(lines), 12)))
    return b"\n".join(lines[:drop] + lines[drop + 1:]), f"drop line {drop}"


def _check_case(path: Path, out: Path, config) -> str:
    """Run the stage on one file: "ok" or "input"; raises on anything else."""
    take = Take.for_source(path, out)
    try:
        [layer] = run(take, config)
    except InputError as err:
        message = str(err)
        assert "\n" not in message and str(path) in message, f"bad message: {message!r}"
        leftovers = [p for p in out.rglob("*") if p.is_file()] if out.exists() else []
        assert leftovers == [], f"files left after an InputError: {leftovers}"
        return "input"
    data = read_markers_layer(layer)
    assert data.marker_count > 0 and data.valid.any() and np.isfinite(data.positions).all()
    assert validate_layer(layer) == []
    return "ok"


@pytest.mark.slow
def test_mutated_recordings_give_a_layer_or_a_clean_error(tmp_path, synthetic_c3d, write_trc, real_c3d):
    """Mutate real and synthetic takes >= 300 times; every case ends in a valid layer or an InputError."""
    config = load_config()
    sources = {"synthetic.c3d": synthetic_c3d("base.c3d", frame_count=60, extra_labels=["*1", "Sam:LKneeAngles"],
                                              nan_gaps=[(3, 1), (4, 1)])}
    trc_source = write_trc(sources["synthetic.c3d"], tmp_path / "base.trc").read_bytes()
    for name in REAL_FILES:
        try:
            sources[name] = real_c3d(name)
        except pytest.skip.Exception:
            break
    originals = {name: Path(path).read_bytes() for name, path in sources.items()}
    names = sorted(originals)
    rng = np.random.default_rng(SEED)
    outcomes: dict[str, int] = {}
    failures: list[str] = []
    cases = [(kind, names[i % len(names)]) for i in range(CASES_PER_KIND) for kind in KINDS]
    cases += [("trc", "base.trc")] * 40
    started = time.perf_counter()
    with memory_guard():
        for index, (kind, name) in enumerate(cases):
            if kind == "trc":
                data, recipe = mutate_text(rng, trc_source)
                path = tmp_path / f"case{index}.trc"
            else:
                data, recipe = mutate_c3d(rng, originals[name], kind)
                path = tmp_path / f"case{index}.c3d"
            path.write_bytes(data)
            try:
                with time_guard(CASE_SECONDS), warnings.catch_warnings():
                    warnings.simplefilter("error")  # a warning on stderr is a failure too
                    outcome = _check_case(path, tmp_path / f"out{index}", config)
            except (Exception, CaseTimeout) as err:  # noqa: BLE001 - collected and reported below
                failures.append(f"case {index} ({name}, {kind}: {recipe}): {type(err).__name__}: {err}")
                outcome = "failed"
            outcomes[outcome] = outcomes.get(outcome, 0) + 1
            path.unlink()
    elapsed = time.perf_counter() - started
    assert len(cases) >= 300
    summary = f"{len(failures)} of {len(cases)} cases failed ({elapsed:.0f} s):\n" + "\n".join(failures[:20])
    assert not failures, summary
    # Both outcomes occur: the mutations are neither all harmless nor all fatal.
    assert outcomes.get("ok", 0) > 10 and outcomes.get("input", 0) > 10, outcomes
