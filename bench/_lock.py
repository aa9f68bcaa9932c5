"""Serialise the timed part of benchmarks that run as parallel processes on one GPU.

Compilation is CPU-bound and runs in parallel; each process takes the lock only around its
warm-up and timed calls, so no two timed sections share the card.
"""

import contextlib
import fcntl


@contextlib.contextmanager
def timed_section(path: str | None):
    """Hold an exclusive `flock` on `path` (no-op when None) for the duration of the block."""
    if path is None:
        yield
        return
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
