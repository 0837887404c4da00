"""The job lock (pipeline.lock): one owner at a time, a reused PID or a stopped foreign owner is stale, a live one is not."""

from __future__ import annotations

import json
import multiprocessing
import os
import socket
import subprocess
import time
from pathlib import Path

import pytest

from bench.lock_race import race
from pipeline import lock as job_lock
from pipeline.errors import UserError
from pipeline.stores import JobDir

ROOT = Path(__file__).resolve().parents[1]


def _contender(roots, barrier, done, results):
    # for each job directory: claim at the same moment as the others, and a winner holds the
    # lock until every contender has tried
    for root in roots:
        job = JobDir(root)
        barrier.wait()
        try:
            job.claim("test")
            won = True
        except UserError:
            won = False
        results.put((str(root), won))
        done.wait()
        if won:
            job.release()
        barrier.wait()  # released before the next trial's prepare step
    results.close()
    results.join_thread()  # the queue's feeder thread must flush before os._exit
    os._exit(0)  # no atexit or inherited pytest teardown in the child


def _races(roots, contenders=3, prepare=None):
    """Winners per job directory of ``roots`` when ``contenders`` processes claim each at once."""
    ctx = multiprocessing.get_context("fork")
    barrier, done, results = ctx.Barrier(contenders), ctx.Barrier(contenders), ctx.Queue()
    for root in roots:
        if prepare:
            prepare(root)
    procs = [ctx.Process(target=_contender, args=(roots, barrier, done, results)) for _ in range(contenders)]
    for p in procs:
        p.start()
    wins = {str(r): 0 for r in roots}
    for _ in range(contenders * len(roots)):
        root, won = results.get(timeout=60)
        wins[root] += won
    for p in procs:
        p.join(30)
    return [wins[str(r)] for r in roots]


def test_simultaneous_claims_have_exactly_one_winner(tmp_path):
    roots = [tmp_path / f"job{trial}" for trial in range(20)]
    assert _races(roots) == [1] * 20
    for root in roots:
        assert not (root / "state" / "job.lock").exists()  # the winner released


def _write_lock(job: JobDir, age: float, **fields):
    job.state.mkdir(parents=True, exist_ok=True)
    info = {"host": socket.gethostname(), "pid": os.getpid(), "start": 0.0, "command": "run x", "claimed": 0.0,
            "token": "t" * 32, "lease_s": job_lock.LEASE_S, **fields}
    path = job.state / job_lock.LOCK_NAME
    path.write_text(json.dumps(info))
    then = time.time() - age
    os.utime(path, (then, then))
    return path


def test_a_stale_lock_is_taken_over_by_exactly_one(tmp_path):
    roots = [tmp_path / f"job{trial}" for trial in range(20)]
    assert _races(roots, prepare=lambda root: _write_lock(JobDir(root), 3600, host="elsewhere.example", pid=1)) == [1] * 20


def test_live_owner_refused_and_release(tmp_path):
    a, b = JobDir(tmp_path), JobDir(tmp_path)
    a.claim("run one")
    owner = b.owner()
    assert owner["alive"] and owner["pid"] == os.getpid() and owner["host"] == socket.gethostname()
    assert owner["start"] == pytest.approx(job_lock.process_start(os.getpid()))
    with pytest.raises(UserError, match="already running"):
        b.claim("run two")
    a.release()
    assert b.owner() is None
    b.claim("run two")
    assert b.owner()["command"] == "run two"
    b.release()


def test_reused_pid_is_not_the_owner(tmp_path):
    # this process's PID with another start time: the recorded owner was another process, now gone
    job = JobDir(tmp_path)
    _write_lock(job, 0.0, start=job_lock.process_start(os.getpid()) - 1000.0)
    assert job.owner()["alive"] is False
    job.claim("run")  # taken over although its lease is fresh: on this host the PID decides
    assert job.owner()["alive"] and job.owner()["command"] == "run"
    job.release()


def test_dead_pid_on_this_host_is_stale(tmp_path):
    proc = subprocess.Popen(["true"])
    proc.wait()
    job = JobDir(tmp_path)
    _write_lock(job, 0.0, pid=proc.pid, start=time.time())
    assert job.owner()["alive"] is False


def test_foreign_host_fresh_lease_refused_expired_taken_over(tmp_path):
    job = JobDir(tmp_path)
    _write_lock(job, 1.0, host="elsewhere.example", pid=1)
    owner = job.owner()
    assert owner["alive"] and owner["host"] == "elsewhere.example"
    with pytest.raises(UserError, match="elsewhere.example"):
        job.claim("run")
    _write_lock(job, job_lock.STALE_AFTER_S + 5, host="elsewhere.example", pid=1)
    assert job.owner()["alive"] is False
    job.claim("run")
    assert job.owner()["host"] == socket.gethostname()
    job.release()


def test_an_unreadable_lock_is_judged_by_its_lease(tmp_path):
    job = JobDir(tmp_path)
    path = _write_lock(job, 1.0)
    path.write_text("")  # the owner died between the create and the write
    assert job.owner()["alive"]
    then = time.time() - job_lock.STALE_AFTER_S - 1
    os.utime(path, (then, then))
    assert job.owner()["alive"] is False


def test_the_owner_renews_its_lease(tmp_path, monkeypatch):
    monkeypatch.setattr(job_lock, "LEASE_S", 0.02)
    job = JobDir(tmp_path)
    job.claim("run")
    path = job.state / job_lock.LOCK_NAME
    old = time.time() - 100
    os.utime(path, (old, old))
    deadline = time.time() + 10
    while path.stat().st_mtime < old + 50 and time.time() < deadline:
        time.sleep(0.02)
    assert path.stat().st_mtime > old + 50
    job.release()
    assert not path.exists()


def test_release_leaves_another_owners_lock(tmp_path):
    a = JobDir(tmp_path)
    a.claim("run")
    path = a.state / job_lock.LOCK_NAME
    info = json.loads(path.read_text())
    path.write_text(json.dumps({**info, "token": "someone else"}))  # taken over meanwhile
    a.release()
    assert path.exists()


def test_status_shows_the_owner(tmp_path):
    from pipeline.job import status

    job = JobDir(tmp_path)
    job.config_path.parent.mkdir(parents=True, exist_ok=True)
    job.config_path.write_text("")
    job.claim("run cfg.toml")
    try:
        info = status(tmp_path)
        assert info["running"] and info["pid"] == os.getpid() and info["command"] == "run cfg.toml"
    finally:
        job.release()
    assert status(tmp_path)["running"] is False


# ----------------------------------------------------------------------------
# two `radiosity run` on one job directory

@pytest.mark.slow
def test_two_simultaneous_runs_exactly_one_runs(tmp_path):
    # one trial here; python -m bench.lock_race runs 20
    for trial in range(1):
        codes, outs, finished = race(tmp_path, trial)
        assert sorted(c == 0 for c in codes) == [False, True], (codes, outs)
        loser = outs[codes.index(next(c for c in codes if c != 0))]
        assert "already running" in loser
        assert finished and (tmp_path / f"job{trial}" / "timings.json").is_file()
