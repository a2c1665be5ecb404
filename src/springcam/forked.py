"""Independent pieces of one stage spread over the machine's cores by forked workers.

A forked child inherits the parent's arrays, so nothing is pickled on the way in and only
the results come back (through a pipe). Plain ``os.fork`` is used, not a
``multiprocessing.Pool``: no threads, queues or shared locks in this process (a pool's
``terminate`` can hang on its task queue's lock), and no ``__main__`` re-imported (spawn
would re-run a user's script without a main guard). What a child runs is plain numpy and
GEOS, and it leaves by ``os._exit``; what it logs is handled by this process's handlers
when its result is collected. Off Linux (no fork on Windows; an unsafe one on macOS), with
one core, or with ``SPRINGCAM_JOBS=1``, the pieces run in this process, in order: the results are the
same either way.

    results = forked_map(solve_one, len(pieces))   # [solve_one(0), solve_one(1), …]
    ahead = Beside(try_next)                         # runs while this process goes on
    ahead.result()                                   # its return value (or its error)
    ahead.cancel()                                   # when it is not needed after all
"""

from __future__ import annotations

import logging
import os
import pickle
import signal
import sys

log = logging.getLogger(__name__)

#: environment variable: most worker processes (1 = everything in this process)
JOBS_ENV = "SPRINGCAM_JOBS"

_inside = False  # True in a forked worker: it forks no workers of its own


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


def _can_fork(pieces: int) -> bool:
    # Linux only: macOS has fork, but a forked child of a process that loaded its system
    # frameworks may crash (hence spawn, its default)
    return min(cores(), pieces) >= 2 and sys.platform.startswith("linux") and not _inside


class _Records(logging.Handler):
    """A forked worker's log records, kept to be handled by the parent's own handlers."""

    def __init__(self):
        super().__init__()
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        record.msg, record.args = record.getMessage(), None  # picklable whatever the args
        if record.exc_info:
            record.exc_text = logging.Formatter().formatException(record.exc_info)
            record.exc_info = None
        self.records.append(record)


def _in_child() -> _Records:
    """A forked worker's own log handler and streams: the parent's may be held by one of
    its threads at the fork (a progress display writing to stderr) and would never be
    released here."""
    global _inside
    _inside = True
    keep = _Records()
    logging.getLogger().handlers = [keep]
    for logger in list(logging.Logger.manager.loggerDict.values()):
        if isinstance(logger, logging.Logger) and logger.handlers:
            logger.handlers = []
    sys.stdout = open(os.dup(1), "w", buffering=1)  # noqa: SIM115 - lives until os._exit
    sys.stderr = open(os.dup(2), "w", buffering=1)  # noqa: SIM115
    return keep


def _before_fork() -> None:
    """Stop the thread pools of libraries that keep one between calls: a forked child has
    none of those threads and would wait for them for ever (HiGHS, whose scheduler the
    axis search's segmentations use, spun 15 minutes in a child). They start again on
    their next use, here and in the child."""
    highspy = sys.modules.get("highspy")
    if highspy is not None:
        highspy.Highs.resetGlobalScheduler(True)


class _Child:
    """A forked process running ``fn()``; its pickled ``(ok, value, log records)`` comes
    back by a pipe, and the records are handled here when it is asked."""

    def __init__(self, fn, *, nice: int = 0):
        read, write = os.pipe()
        _before_fork()
        try:
            pid = os.fork()
        except OSError:  # no process to be had: nothing may stay open
            os.close(read)
            os.close(write)
            raise
        if pid == 0:  # the child: never returns
            code = 0
            try:
                os.close(read)
                keep = _in_child()
                if nice:
                    try:
                        os.nice(nice)
                    except OSError:  # not allowed here: at the parent's priority
                        pass
                try:
                    out = (True, fn())
                except BaseException as exc:  # noqa: BLE001 - sent to the parent, raised there
                    out = (False, exc)
                try:
                    data = pickle.dumps(out + (keep.records,), protocol=pickle.HIGHEST_PROTOCOL)
                except Exception as exc:  # noqa: BLE001
                    data = pickle.dumps((False, RuntimeError(f"a forked worker's result: {exc}"),
                                         keep.records))
                with os.fdopen(write, "wb") as f:
                    f.write(data)
            except BaseException:  # noqa: BLE001 - nothing may escape into the parent's code
                code = 1
            finally:
                os._exit(code)
        os.close(write)
        self.pid, self._read = pid, read

    def result(self):
        try:
            with os.fdopen(self._read, "rb") as f:
                data = f.read()
        finally:
            self._read = None
            os.waitpid(self.pid, 0)
            self.pid = None
        if not data:
            raise RuntimeError("a forked worker ended without an answer (killed?)")
        ok, value, records = pickle.loads(data)
        for record in records:  # as if it had been logged here
            logging.getLogger(record.name).handle(record)
        if not ok:
            raise value
        return value

    def kill(self) -> None:
        if self.pid is not None:
            try:
                os.kill(self.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            os.waitpid(self.pid, 0)
            self.pid = None
        if self._read is not None:
            os.close(self._read)
            self._read = None


#: bytes of one piece's index in the queue ``forked_map`` deals from
_INDEX = 8


def forked_map(fn, n: int, *, order=None) -> list:
    """``[fn(0), …, fn(n - 1)]``, computed by forked workers when that can help.

    order : optional sequence of the indices, the biggest pieces first
    The pieces are dealt from one queue (a pipe holding their indices in that order): each
    worker, this process among them, takes the next one when it has finished its last, so
    a piece that takes longer than its size said (a layer's contours that need many
    keyframes) does not hold the others back. An exception in a piece is raised here, as
    ``fn`` would raise it.
    """
    if not _can_fork(n):
        return [fn(i) for i in range(n)]
    workers = min(cores(), n)
    order = list(range(n)) if order is None else [int(i) for i in order]
    # the queue holds positions in ``order`` of runs of ``chunk`` pieces: one piece a
    # position while they fit the pipe (thousands; more pieces take a few at a time)
    chunk = -(-n * _INDEX // _PIPE_HOLDS)
    queue_r, queue_w = os.pipe()
    try:
        os.write(queue_w, b"".join(k.to_bytes(_INDEX, "little") for k in range(0, n, chunk)))
    finally:
        os.close(queue_w)  # once it is empty, a read finds the end: the work is done

    def take() -> list:
        done = []
        while True:
            # a pipe read is whole against other readers, and the queue holds whole entries
            got = os.read(queue_r, _INDEX)
            if len(got) < _INDEX:
                return done
            k = int.from_bytes(got, "little")
            done += [(i, fn(i)) for i in order[k:k + chunk]]

    children = []
    try:
        try:
            for _ in range(workers - 1):
                children.append(_Child(take))
        except OSError as exc:  # no processes here (a sandbox): what is left, in turn
            log.info("working in this process (%s)", exc)
        got = take()
        for c in children:
            got += c.result()
    finally:
        for c in children:
            c.kill()
        os.close(queue_r)
    out = [None] * n
    for i, r in got:
        out[i] = r
    return out


#: bytes a pipe takes without a reader (Linux: 64 KiB; POSIX promises 512 at least)
_PIPE_HOLDS = 65536


#: niceness of a ``Beside(background=True)`` worker: it runs on what the others leave
BACKGROUND_NICE = 10


class Beside:
    """``fn()`` run by a forked worker beside what this process does next (with one
    core, without fork, or inside a worker already: run here when ``result`` is asked).
    ``background``: work whose result is asked for much later (a measurement beside the
    springs) runs at BACKGROUND_NICE, so that it takes the cores this process and its other
    workers leave idle, not theirs."""

    def __init__(self, fn, *, background: bool = False):
        self._fn, self._child, self._asked = fn, None, False
        if _can_fork(2):
            try:
                self._child = _Child(fn, nice=BACKGROUND_NICE if background else 0)
            except OSError as exc:  # no processes here (a sandbox): run when asked
                log.info("working in this process (%s)", exc)

    @property
    def pid(self) -> int | None:
        """The worker's process id (None: it runs here, or the worker has ended)."""
        return None if self._child is None else self._child.pid

    def result(self):
        """What ``fn()`` returned; its exception is raised here (asked once)."""
        if self._asked:
            raise RuntimeError("a Beside's result is asked once")
        self._asked = True
        if self._child is None:
            return self._fn()
        try:
            return self._child.result()
        finally:
            self.cancel()

    def cancel(self) -> None:
        """Stop the worker (a no-op once it has finished, or when there is none)."""
        if self._child is not None:
            self._child.kill()
            self._child = None


class Warm:
    """One job for a forked worker that gets ready for it before the job is known.

    ``ready()`` (the imports the job needs: matplotlib, OCCT, 0.5-2 s of a plan's last
    stages) runs at once, at BACKGROUND_NICE: on the core a serial stage (layering, the
    shape) leaves idle. ``submit(fn, *args)`` sends the job; ``fn`` is a module-level
    function and ``fn`` and ``args`` go by pickle (the worker was forked before they
    existed), through a file, so that sending never waits on a worker still getting ready.
    ``result()`` is its value (its error is raised here), ``cancel()`` ends the worker,
    given a job or not. The job runs at BACKGROUND_NICE too (a process cannot lower its
    niceness again): this process goes first, and the worker has the cores once this one
    waits for it. Without forked workers (one core, SPRINGCAM_JOBS=1, inside a worker), the
    job runs here when its result is asked.

        ahead = Warm(load_matplotlib)          # ready while the shape is found
        ahead.submit(draw, geometry, folder)   # later
        ahead.result()
    """

    def __init__(self, ready=None):
        self._child = self._send = self._job = self._file = None
        self._asked = False
        if not _can_fork(2):
            return
        read, write = os.pipe()
        try:
            self._child = _Child(lambda: _serve(read, write, ready), nice=BACKGROUND_NICE)
            self._send = write
        except OSError as exc:  # no processes here (a sandbox): the job runs when asked
            log.info("working in this process (%s)", exc)
            os.close(write)
        finally:
            os.close(read)

    def submit(self, fn, *args) -> Warm:
        """Give the worker its job, ``fn(*args)`` (once); returns this ``Warm``."""
        if self._job is not None:
            raise RuntimeError("a Warm worker takes one job")
        self._job = (fn, args)
        if self._send is None:
            return self
        import tempfile

        fd, self._file = tempfile.mkstemp(prefix="springcam-job-", suffix=".pickle")
        with os.fdopen(fd, "wb") as f:
            pickle.dump(self._job, f, protocol=pickle.HIGHEST_PROTOCOL)
        try:
            # one line of a few bytes: the pipe holds it whole (other workers forked since
            # hold its write end too, so the worker reads up to the line's end, not EOF)
            os.write(self._send, self._file.encode() + b"\n")
        except BrokenPipeError:  # it failed getting ready: result() says why
            pass
        os.close(self._send)
        self._send = None
        return self

    @property
    def pid(self) -> int | None:
        """The worker's process id (None: the job runs here, or the worker has ended)."""
        return None if self._child is None else self._child.pid

    def result(self):
        """What the job returned; its exception is raised here (asked once)."""
        if self._job is None:
            raise RuntimeError("a Warm worker's result is asked before its job was submitted")
        if self._asked:
            raise RuntimeError("a Warm worker's result is asked once")
        self._asked = True
        if self._child is None:
            fn, args = self._job
            return fn(*args)
        try:
            return self._child.result()
        finally:
            self.cancel()

    def cancel(self) -> None:
        """Stop the worker (a no-op once it has finished, or when there is none)."""
        if self._send is not None:  # no job came (the worker is stopped below)
            os.close(self._send)
            self._send = None
        if self._child is not None:
            self._child.kill()
            self._child = None
        if self._file is not None:
            try:
                os.unlink(self._file)
            except FileNotFoundError:  # the worker took it
                pass
            self._file = None


def _serve(read: int, write: int, ready):
    """A ``Warm`` worker's life: get ready, then wait for the job's file and run it."""
    os.close(write)
    if ready is not None:
        ready()
    line = b""
    while not line.endswith(b"\n"):
        got = os.read(read, 4096)
        if not got:
            return None  # cancelled before a job came
        line += got
    os.close(read)
    path = line[:-1].decode()
    with open(path, "rb") as f:
        fn, args = pickle.load(f)
    os.unlink(path)
    return fn(*args)
