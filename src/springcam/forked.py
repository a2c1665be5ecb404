"""Independent pieces of one stage spread over the machine's cores by forked workers.

A forked child inherits the parent's arrays, so nothing is pickled on the way in (only
each piece's index) and only the results come back. Fork is what makes that cheap and
safe here: no ``__main__`` is re-imported (spawn would re-run a user's script without a
main guard), and the work done in a child is plain numpy and GEOS. Where fork does not
exist (Windows, macOS' default), with one core, or with ``SPRINGCAM_JOBS=1``, the pieces
run in this process, in order: the results are the same either way.

    results = forked_map(solve_one, len(pieces))   # [solve_one(0), solve_one(1), …]
    ahead = Beside(try_next)                         # runs while this process goes on
    ahead.result()                                   # its return value (or its error)
    ahead.cancel()                                   # when it is not needed after all
"""

from __future__ import annotations

import logging
import multiprocessing
import os

log = logging.getLogger(__name__)

#: environment variable: most worker processes (1 = everything in this process)
JOBS_ENV = "SPRINGCAM_JOBS"

_task = None  # the function the forked workers call (inherited, never pickled)


def cores() -> int:
    """Worker processes a stage may use: the cores this process may run on, or
    ``SPRINGCAM_JOBS`` when that is set to fewer."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        n = os.cpu_count() or 1
    asked = os.environ.get(JOBS_ENV, "").strip()
    if asked.isdigit() and int(asked) >= 1:
        n = min(n, int(asked))
    return max(n, 1)


def _run(i: int):
    return _task(i)


def _can_fork(pieces: int) -> bool:
    return (min(cores(), pieces) >= 2 and "fork" in multiprocessing.get_all_start_methods()
            and _task is None)  # (_task set: inside a forked worker already)


def forked_map(fn, n: int, *, order=None) -> list:
    """``[fn(0), …, fn(n - 1)]``, computed by forked workers when that can help.

    order : optional sequence of the indices, the biggest pieces first (they are handed out
        in that order, one at a time, so that the cores finish together)
    An exception in a piece is raised here, as ``fn`` would raise it.
    """
    global _task
    if not _can_fork(n):
        return [fn(i) for i in range(n)]
    workers = min(cores(), n)
    order = list(range(n)) if order is None else [int(i) for i in order]
    _task = fn
    try:
        with multiprocessing.get_context("fork").Pool(workers) as pool:
            done = pool.map(_run, order, chunksize=1)
    except OSError as exc:  # no processes here (a sandbox): the same results, in turn
        log.info("working in this process (%s)", exc)
        return [fn(i) for i in range(n)]
    finally:
        _task = None
    out = [None] * n
    for i, r in zip(order, done, strict=True):
        out[i] = r
    return out


def _adopt(fn) -> None:  # a Beside's worker: its one task
    global _task
    _task = fn


def _call():
    return _task()


class Beside:
    """``fn()`` run by a forked worker beside what this process does next (with one
    core, without fork, or inside a worker already: run here when ``result`` is asked)."""

    def __init__(self, fn):
        self._fn, self._pool, self._job, self._asked = fn, None, None, False
        if _can_fork(2):
            try:
                # fork: the initializer and its argument are inherited, not pickled
                self._pool = multiprocessing.get_context("fork").Pool(
                    1, initializer=_adopt, initargs=(fn,))
                self._job = self._pool.apply_async(_call)
            except OSError as exc:
                log.info("working in this process (%s)", exc)
                self.cancel()

    def result(self):
        """What ``fn()`` returned; its exception is raised here (asked once)."""
        if self._asked:
            raise RuntimeError("a Beside's result is asked once")
        self._asked = True
        if self._job is None:
            return self._fn()
        try:
            return self._job.get()
        finally:
            self.cancel()

    def cancel(self) -> None:
        """Stop the worker (a no-op once it has finished, or when there is none)."""
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()
            self._pool, self._job = None, None
