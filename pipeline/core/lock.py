"""One process per take folder: an exclusive lock held while a run writes the take's files.

    with take_lock(take.directory):      # InputError "... is being processed by PID n" if held
        ...write layers...

The lock is `fcntl.flock` on `DIR/<take>/.lock`, so the kernel releases it when the holder dies
(a killed run never blocks the next one). The file holds the holder's PID, for the message.
While it is held, the temporary files a killed writer left behind (`.<name>.*.tmp.<suffix>`,
see `atomic.atomic_path`) belong to nobody and are removed.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
from pathlib import Path
from typing import Iterator

from .errors import InputError

__all__ = ["LOCK_NAME", "take_lock"]

LOCK_NAME = ".lock"


def _holder(path: Path) -> str:
    try:
        pid = path.read_text().strip()
    except OSError:
        return "another process"
    return f"PID {pid}" if pid.isdigit() else "another process"


def _remove_debris(directory: Path) -> None:
    """Temporary files of writers that were killed: nobody else writes here while we hold the lock."""
    for leftover in directory.glob(".*.tmp*"):
        with contextlib.suppress(OSError):
            leftover.unlink()


@contextlib.contextmanager
def take_lock(directory: Path) -> Iterator[None]:
    """Hold the take folder's lock (created with the folder when needed) for the `with` body.

    Raises InputError naming the folder and the holder's PID when another run holds it.
    """
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / LOCK_NAME
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            os.close(fd)
            if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise InputError(f"{directory}: take is being processed by {_holder(path)}; wait for it to finish") from None
            raise
        # The previous holder may have removed the file between our open and our lock: then the
        # lock is on a file nobody else will see; take the lock on the current file instead.
        try:
            if os.stat(path).st_ino == os.fstat(fd).st_ino:
                break
        except FileNotFoundError:
            pass
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        _remove_debris(directory)
        yield
    finally:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        os.close(fd)
