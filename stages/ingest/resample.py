"""Frame ranges (`--frames START:END`) and resampling (`--rate-out HZ`) that respect gaps.

Resampling is linear between the two recorded frames around each new time. A new sample is
valid only when both of them are (or when it falls exactly on a valid one): a gap stays a gap,
nothing is interpolated across it.
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.core.errors import InputError

__all__ = ["parse_frame_range", "select_frames", "resample"]

_EPS = 1e-9


def parse_frame_range(text: str, first: int, last: int) -> tuple[int, int]:
    """`"100:250"` (END inclusive, the file's own frame numbers; either side may be empty).

    Raises InputError when the text is malformed or the range holds no frame of [first, last].
    """
    spec = text.strip()
    if not spec:
        return first, last
    parts = spec.split(":")
    if len(parts) != 2:
        raise InputError(f"--frames {text!r}: expected START:END (frame numbers, END inclusive)")
    try:
        start = int(parts[0]) if parts[0].strip() else first
        end = int(parts[1]) if parts[1].strip() else last
    except ValueError:
        raise InputError(f"--frames {text!r}: START and END must be whole frame numbers") from None
    if end < start:
        raise InputError(f"--frames {text!r}: END is before START")
    start, end = max(start, first), min(end, last)
    if end < start:
        raise InputError(f"--frames {text!r}: no frame in range; the take has frames {first}..{last}")
    return start, end


def select_frames(frame_numbers: np.ndarray, start: int, end: int) -> slice:
    """Slice of the frames whose numbers lie in [start, end] (frame numbers increase)."""
    lo = int(np.searchsorted(frame_numbers, start, side="left"))
    hi = int(np.searchsorted(frame_numbers, end, side="right"))
    return slice(lo, hi)


def resample(
    positions: np.ndarray, valid: np.ndarray, frame_numbers: np.ndarray, rate: float, rate_out: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Resample to `rate_out` Hz over the same time span.

    Args:
        positions: (F, M, 3) float; valid: (F, M) bool; frame_numbers: (F,) increasing ints.

    Returns:
        positions (F', M, 3) float32, valid (F', M), frame_numbers (F',) at `rate_out` (the new
        frame `k` is at time k / rate_out, on the same clock as the input's n / rate).
    """
    if not (math.isfinite(rate_out) and rate_out > 0):
        raise InputError(f"--rate-out {rate_out!r}: expected a rate in Hz above 0")
    t_first, t_last = frame_numbers[0] / rate, frame_numbers[-1] / rate
    k_first = math.ceil(t_first * rate_out - _EPS)
    k_last = math.floor(t_last * rate_out + _EPS)
    if k_last < k_first:
        raise InputError(f"--rate-out {rate_out:g}: the take ({len(frame_numbers)} frames) is shorter than one output frame")
    new_frames = np.arange(k_first, k_last + 1, dtype=np.int64)
    # Bracketing input frames of each new time, in frame units of the input clock.
    where = new_frames * (rate / rate_out)
    count = len(frame_numbers)
    lo = np.clip(np.searchsorted(frame_numbers, where + _EPS, side="right") - 1, 0, count - 1)
    frac = np.clip(where - frame_numbers[lo], 0.0, None)
    exact = frac < 1e-6
    hi = np.where(exact, lo, np.minimum(lo + 1, count - 1))
    frac = np.where(exact, 0.0, frac / np.maximum(frame_numbers[hi] - frame_numbers[lo], 1))
    w = frac[:, None, None].astype(np.float64)
    out = positions[lo] * (1.0 - w) + positions[hi] * w
    # Valid only between two valid, neighbouring recorded frames: never across a gap.
    ok = valid[lo] & valid[hi] & ((frame_numbers[hi] - frame_numbers[lo]) <= 1)[:, None]
    out = np.where(ok[..., None], out, 0.0)
    return out.astype(np.float32), ok, new_frames
