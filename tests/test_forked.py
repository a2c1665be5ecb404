"""``forked_map``: the same results as a loop, in the caller's order, from other processes
when there are cores to spare, and in this process when told so."""

import os
import sys
import time

import numpy as np
import pytest

from springcam import forked
from springcam.errors import GeometryError


def test_forked_workers_give_the_results_of_a_loop_in_order(monkeypatch):
    monkeypatch.setattr(forked, "cores", lambda: 2)
    data = np.arange(40.0).reshape(8, 5)  # inherited by the workers, not sent to them

    def piece(i):
        time.sleep(0.05)
        return os.getpid(), float(data[i].sum()) * (i + 1)

    got = forked.forked_map(piece, len(data), order=[7, 3, 0, 1, 2, 4, 5, 6])
    assert [r for _, r in got] == [float(data[i].sum()) * (i + 1) for i in range(len(data))]
    if sys.platform.startswith("linux"):  # this process takes some pieces, a worker the rest
        assert len({pid for pid, _ in got}) == 2
    assert not forked._inside


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="forks on Linux only")
def test_a_long_piece_does_not_hold_back_the_others(monkeypatch):
    """The pieces are taken from one queue: while one process works on a long piece, the
    other takes every short one (dealt in shares beforehand, half of them would wait)."""
    monkeypatch.setattr(forked, "cores", lambda: 2)

    def piece(i):
        time.sleep(1.0 if i == 0 else 0.05)
        return os.getpid()

    got = forked.forked_map(piece, 9)
    assert all(pid != got[0] for pid in got[1:])  # shares dealt beforehand: 2, 4, 6, 8 too


def test_one_job_works_in_this_process(monkeypatch):
    monkeypatch.setenv(forked.JOBS_ENV, "1")
    assert forked.cores() == 1
    assert {pid for pid in forked.forked_map(lambda i: os.getpid(), 3)} == {os.getpid()}


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="forks on Linux only")
def test_without_processes_to_fork_the_pieces_run_here_and_nothing_stays_open(monkeypatch):
    """A sandbox that refuses fork (EAGAIN): the same results in this process, as the pool
    before gave, and the pipe made for the child is closed again."""
    monkeypatch.setattr(forked, "cores", lambda: 4)

    def refuse():
        raise BlockingIOError(11, "Resource temporarily unavailable")

    monkeypatch.setattr(forked.os, "fork", refuse)
    before = len(os.listdir("/proc/self/fd"))
    got = forked.forked_map(lambda i: (os.getpid(), i * i), 6)
    assert got == [(os.getpid(), i * i) for i in range(6)]
    assert len(os.listdir("/proc/self/fd")) == before


def test_a_piece_that_fails_raises_its_error_here(monkeypatch):
    monkeypatch.setattr(forked, "cores", lambda: 2)

    def piece(i):
        if i == 2:
            raise GeometryError("layer 2 is not a closed strip")
        return i

    with pytest.raises(GeometryError, match="layer 2 is not a closed strip"):
        forked.forked_map(piece, 4)
    with pytest.raises(GeometryError, match="layer 2 is not a closed strip"):
        forked.forked_map(piece, 4, order=[2, 0, 1, 3])  # raised here, not in a worker
    assert not forked._inside


def test_a_job_beside_runs_in_another_process_and_raises_here(monkeypatch):
    monkeypatch.setattr(forked, "cores", lambda: 2)
    job = forked.Beside(lambda: os.getpid())
    pid = job.result()
    if sys.platform.startswith("linux"):
        assert pid != os.getpid()
    with pytest.raises(RuntimeError, match="asked once"):
        job.result()

    def fails():
        raise GeometryError("windings 0.4 mm apart")

    with pytest.raises(GeometryError, match="windings 0.4 mm apart"):
        forked.Beside(fails).result()
    slow = forked.Beside(lambda: __import__("time").sleep(30))
    child = slow._child.pid if slow._child is not None else None
    slow.cancel()  # at once, not after 30 s
    slow.cancel()  # twice is fine
    assert slow._child is None
    if child is not None:
        with pytest.raises(ChildProcessError):
            os.waitpid(child, 0)  # gone and reaped


def test_a_job_beside_with_one_job_runs_here_when_asked(monkeypatch):
    monkeypatch.setenv(forked.JOBS_ENV, "1")
    ran = []
    job = forked.Beside(lambda: ran.append(os.getpid()) or len(ran))
    assert ran == []  # not before it is asked
    assert job.result() == 1 and ran == [os.getpid()]


def test_what_a_worker_logs_is_logged_here_when_its_result_comes(monkeypatch, caplog):
    import logging

    monkeypatch.setattr(forked, "cores", lambda: 2)
    log = logging.getLogger("springcam.geometry.springs")

    def piece(i):
        log.warning("S%d: layout %d packs", i, i + 1)
        return i

    with caplog.at_level(logging.INFO):
        assert forked.forked_map(piece, 2) == [0, 1]
        assert forked.Beside(lambda: piece(7)).result() == 7
    got = sorted(r.getMessage() for r in caplog.records if r.name == log.name)
    assert got == ["S0: layout 1 packs", "S1: layout 2 packs", "S7: layout 8 packs"]


def test_workers_solve_with_highs_after_this_process_did():
    """HiGHS keeps a thread pool between solves; a forked worker has none of its threads
    and waited for them for ever (the axis search's segmentations hung). Run in a child
    interpreter, so that a hang fails the test instead of stopping the suite."""
    import subprocess
    import textwrap

    code = textwrap.dedent("""
        import numpy as np
        from springcam import forked
        from springcam.geometry import segmentation as seg
        forked.cores = lambda: 2
        pairs = np.array([[i, i + 1] for i in range(29)])
        w = np.sin(np.arange(30.0))
        here = seg.segment_graph(w, pairs, cones=2)[2]
        got = forked.forked_map(lambda i: seg.segment_graph(w * (i + 1), pairs, cones=2)[2], 4)
        print(here, got)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["1", "[1,", "1,", "1,", "1]"]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="forks on Linux only")
def test_a_background_job_runs_at_a_lower_priority(monkeypatch):
    """``Beside(background=True)`` runs its worker BACKGROUND_NICE nicer than this process
    (it takes what the others leave); a plain one at this process's own priority."""
    monkeypatch.setattr(forked, "cores", lambda: 2)
    mine = os.nice(0)
    assert forked.Beside(lambda: os.nice(0)).result() == mine
    low = forked.Beside(lambda: os.nice(0), background=True).result()
    assert low == min(mine + forked.BACKGROUND_NICE, 19)


def test_more_pieces_than_the_queue_holds_are_queued_a_few_at_a_time(monkeypatch):
    """Pieces beyond what the pipe holds are queued in runs (``chunk`` a queue entry): the
    same results, in order, every piece once."""
    monkeypatch.setattr(forked, "cores", lambda: 2)
    monkeypatch.setattr(forked, "_PIPE_HOLDS", 8 * forked._INDEX)  # 8 entries
    order = list(range(49, -1, -1))
    got = forked.forked_map(lambda i: i * i, 50, order=order)
    assert got == [i * i for i in range(50)]


# ----------------------------------------------------------------------------- Warm

_READY_MARK = "SPRINGCAM_TEST_READY"


def _get_ready():
    """A Warm worker's ``ready``: what it imports stays in its process (marked here)."""
    time.sleep(0.5)
    os.environ[_READY_MARK] = "ready"
    path = os.environ.get(_READY_MARK + "_FILE")
    if path:
        open(path, "w").close()


def _job(values, scale):
    """A Warm worker's job: what it saw (its pid, its readiness) and its answer."""
    return os.getpid(), os.environ.get(_READY_MARK), os.nice(0), float(np.sum(values)) * scale


def _failing_job():
    raise GeometryError("holder plate P3: outline makes no face")


def test_a_warm_worker_is_ready_before_its_job_exists(monkeypatch, tmp_path):
    """``Warm(ready)`` forks now and runs ``ready`` there, nicer than this process; the job,
    made afterwards, goes to it by pickle, and sending it does not wait for ``ready``."""
    monkeypatch.setattr(forked, "cores", lambda: 2)
    monkeypatch.delenv(_READY_MARK, raising=False)
    monkeypatch.setenv(_READY_MARK + "_FILE", str(tmp_path / "ready"))
    worker = forked.Warm(_get_ready)
    child = worker.pid
    assert child not in (None, os.getpid())
    values = np.arange(3_000_000, dtype=np.float64)  # 24 MB: far more than a pipe holds
    worker.submit(_job, values, 2.0)
    assert not (tmp_path / "ready").exists()  # sent while the worker was still getting ready
    pid, ready, nice, total = worker.result()
    assert pid == child
    assert ready == "ready" and os.environ.get(_READY_MARK) is None  # ready ran there only
    assert nice == min(os.nice(0) + forked.BACKGROUND_NICE, 19)
    assert total == 2.0 * float(values.sum())
    assert worker.pid is None  # ended and reaped
    with pytest.raises(RuntimeError, match="asked once"):
        worker.result()
    with pytest.raises(RuntimeError, match="one job"):
        worker.submit(_job, values, 1.0)


def test_a_warm_workers_error_is_raised_here_and_an_unused_one_goes(monkeypatch):
    monkeypatch.setattr(forked, "cores", lambda: 2)
    with pytest.raises(GeometryError, match="outline makes no face"):
        forked.Warm(_get_ready).submit(_failing_job).result()
    idle = forked.Warm(_get_ready)
    pid = idle.pid
    with pytest.raises(RuntimeError, match="before its job"):
        idle.result()
    idle.cancel()  # no job ever came
    idle.cancel()
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, 0)  # gone and reaped


def test_a_warm_worker_with_one_job_runs_it_here_when_asked(monkeypatch):
    monkeypatch.setenv(forked.JOBS_ENV, "1")
    monkeypatch.delenv(_READY_MARK, raising=False)
    worker = forked.Warm(_get_ready)
    assert worker.pid is None
    worker.submit(_job, np.ones(4), 1.0)
    pid, ready, _, total = worker.result()
    assert pid == os.getpid() and total == 4.0
    assert ready is None  # the job needs no readiness of its own: it imports what it uses
