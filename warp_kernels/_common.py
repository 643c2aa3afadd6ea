"""Plumbing shared by the kernel modules: Warp start-up, dtype maps, torch views, threaded launches.

Nothing here compiles: Warp is initialised on the first call that needs it, and each kernel
module builds its kernels in a named Warp module the first time a launcher asks for them.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import threading
from concurrent.futures import ThreadPoolExecutor
from types import SimpleNamespace
from typing import Callable

import torch
import warp as wp

__all__ = [
    "DEVICE",
    "MODULE_OPTIONS",
    "empty",
    "ensure_init",
    "load",
    "module_name",
    "run_chunks",
    "scalar_types",
    "set_thread_count",
    "thread_count",
    "types_for",
    "view",
]

DEVICE = "cpu"
"""Every kernel runs on Warp's CPU device (the project's torch tensors live on the CPU)."""

MODULE_OPTIONS = {"optimization_level": 3}
"""Options of every Warp module built here (backward stays enabled: these kernels are differentiated)."""

_SCALARS = {torch.float32: wp.float32, torch.float64: wp.float64}

_init_lock = threading.Lock()
_initialised = False
_loaded: set[str] = set()

_pool: ThreadPoolExecutor | None = None
_pool_size = 0
_pool_lock = threading.Lock()
_thread_count: int | None = None

# Value written into every bridge output before a launch (None: uninitialised memory). Tests set
# it to inf so entries a kernel forgot to write show up.
_output_fill: float | None = None


_NO_CUDA_DRIVER = b"Could not find or load the NVIDIA CUDA driver"
"""Warp's native library prints this on every CPU-only machine: not news to a CPU pipeline."""


@contextlib.contextmanager
def _without_stderr_line(drop: bytes):
    """Run the body with file descriptor 2 captured, then pass on every line but those with `drop`.

    Warp's native library writes with C `fprintf(stderr)`, below `sys.stderr`, so only the file
    descriptor can be filtered; everything else it prints still reaches stderr.
    """
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as captured:
        os.dup2(captured.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            captured.seek(0)
            kept = [line for line in captured.read().splitlines(keepends=True) if drop not in line]
            if kept:
                sys.stderr.write(b"".join(kept).decode(errors="replace"))
                sys.stderr.flush()


def ensure_init() -> None:
    """Initialise Warp once (cheap after the first call)."""
    global _initialised
    if not _initialised:
        with _init_lock:
            if not _initialised:
                # Warp's banner and per-module load lines would interleave with CLI output and
                # --json; PIPELINE_WARP_VERBOSE=1 brings them back.
                if os.environ.get("PIPELINE_WARP_VERBOSE"):
                    wp.init()
                else:
                    wp.config.quiet = True
                    wp.config.log_level = wp.LOG_WARNING
                    with _without_stderr_line(_NO_CUDA_DRIVER):
                        wp.init()
                _initialised = True


def module_name(concept: str, scalar, *variant: object) -> str:
    """Name of the Warp module holding one concept's kernels for one scalar type (and variant)."""
    parts = [f"warp_kernels.{concept}", scalar.__name__] + [str(v) for v in variant]
    name = ".".join(parts)
    wp.set_module_options(MODULE_OPTIONS, module=name)
    return name


def load(name: str) -> None:
    """Compile or load the Warp module `name` on the CPU, once per process (before threads launch)."""
    if name in _loaded:
        return
    ensure_init()
    with _init_lock:
        if name not in _loaded:
            wp.load_module(name, device=DEVICE)
            _loaded.add(name)


def load_all(names: list[str], workers: int | None = None) -> None:
    """Compile or load several Warp modules, `workers` at a time (default: `thread_count()`)."""
    todo = [name for name in dict.fromkeys(names) if name not in _loaded]
    if not todo:
        return
    ensure_init()
    with _init_lock:
        modules = [wp.get_module(name) for name in todo]
        wp.force_load(device=DEVICE, modules=modules, max_workers=workers or thread_count())
        _loaded.update(todo)


def types_for(dtype: torch.dtype) -> SimpleNamespace:
    """Warp scalar, vector, quaternion and matrix types for a torch float dtype (float32 / float64)."""
    scalar = _SCALARS[dtype]
    return scalar_types(scalar)


def scalar_types(scalar) -> SimpleNamespace:
    """Vector, quaternion and matrix types of a Warp scalar type."""
    return SimpleNamespace(
        scalar=scalar,
        vec3=wp.types.vector(3, scalar),
        quat=wp.types.quaternion(scalar),
        mat33=wp.types.matrix((3, 3), scalar),
        mat34=wp.types.matrix((3, 4), scalar),
        mat44=wp.types.matrix((4, 4), scalar),
    )


def view(tensor: torch.Tensor | None, dtype=None):
    """Zero-copy Warp view of a CPU tensor (a light array descriptor; None stays None).

    The tensor's trailing dimensions must match `dtype`'s shape (3 for vec3, (4, 4) for mat44)
    and be contiguous; leading dimensions may be strided (slices of a batch).
    """
    if tensor is None:
        return None
    return wp.from_torch(tensor, dtype=dtype, requires_grad=False, return_ctype=True)


def empty(shape: tuple[int, ...], like: torch.Tensor) -> torch.Tensor:
    """An output tensor for a launch (dtype and device of `like`); see `_output_fill`."""
    if _output_fill is None:
        return torch.empty(shape, dtype=like.dtype, device=like.device)
    return torch.full(shape, _output_fill, dtype=like.dtype, device=like.device)


def set_output_fill(value: float | None) -> float | None:
    """Fill every bridge output with `value` before launches (tests: inf); returns the old value."""
    global _output_fill
    old, _output_fill = _output_fill, value
    return old


def thread_count() -> int:
    """Python threads a large launch is split over (default: usable cores, at most 4)."""
    if _thread_count is None:
        env = os.environ.get("WARP_KERNELS_THREADS")
        if env:
            return max(1, int(env))
        return max(1, min(4, len(os.sched_getaffinity(0))))
    return _thread_count


def set_thread_count(count: int | None) -> None:
    """Split large launches over `count` threads (None: back to the default)."""
    global _thread_count
    if count is not None and count < 1:
        raise ValueError(f"thread count must be >= 1, got {count}")
    _thread_count = count


def _executor(workers: int) -> ThreadPoolExecutor:
    global _pool, _pool_size
    with _pool_lock:
        if _pool is None or _pool_size < workers:
            # an older, smaller pool finishes its queued chunks and is dropped
            _pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="warp_kernels")
            _pool_size = workers
        return _pool


def chunk_bounds(count: int, work: int, min_work: int) -> list[tuple[int, int]]:
    """Split range(count) into contiguous pieces, one per thread, when `work` items justify it."""
    threads = min(thread_count(), count, max(1, work // max(1, min_work)))
    if threads <= 1:
        return [(0, count)]
    step = -(-count // threads)
    return [(a, min(a + step, count)) for a in range(0, count, step)]


def run_chunks(bounds: list[tuple[int, int]], fn: Callable[[int, int, int], None]) -> None:
    """Run fn(chunk_index, start, stop) for every chunk: the last one here, the others in the pool.

    Warp's CPU launches release the GIL, so chunks run concurrently on separate cores.
    """
    if len(bounds) == 1:
        fn(0, *bounds[0])
        return
    pool = _executor(len(bounds) - 1)
    futures = [pool.submit(fn, i, a, b) for i, (a, b) in enumerate(bounds[:-1])]
    fn(len(bounds) - 1, *bounds[-1])
    for future in futures:
        future.result()


def launch(kernel, dim, inputs, outputs) -> None:
    """Forward launch on the CPU."""
    wp.launch(kernel, dim=dim, inputs=inputs, outputs=outputs, device=DEVICE)


def launch_adjoint(kernel, dim, inputs, outputs, adj_inputs, adj_outputs) -> None:
    """Adjoint launch on the CPU: accumulates into `adj_inputs` (None entries get no gradient)."""
    wp.launch(
        kernel,
        dim=dim,
        inputs=inputs,
        outputs=outputs,
        adj_inputs=adj_inputs,
        adj_outputs=adj_outputs,
        adjoint=True,
        device=DEVICE,
    )


def zeros_or_none(needed: bool, like: torch.Tensor) -> torch.Tensor | None:
    """A zero gradient buffer shaped like `like` when `needed`, else None."""
    return torch.zeros_like(like, memory_format=torch.contiguous_format) if needed else None
