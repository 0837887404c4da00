"""The job lock: one process at a time works on a job directory, also across hosts on shared storage.

``JOBDIR/state/job.lock`` is the lock.  It is claimed by creating it with
``O_CREAT | O_EXCL`` (atomic on local file systems and on NFS v3 and later;
``fcntl.flock`` is not honoured across NFS clients), and holds its owner's
identity as JSON: host, PID, the process's start time (``psutil``'s
``create_time``, so that a PID the system has since given to another
process does not read as the owner), the command and a random token.

While the owner works, a daemon thread renews the lease: it touches the
file every :data:`LEASE_S` seconds.  Whether the owner still runs is decided

* on the owner's own host, by its PID and start time (a killed owner is
  seen at once, whatever its lease);
* on another host, by the lease: an owner whose file was not touched for
  :data:`STALE_AFTER_S` (several lease periods) has stopped.  This compares
  the file's mtime, set by the storage's clock, with this host's clock: the
  hosts' clocks must agree to well within that time.

A stale lock is taken over under a second lock, ``job.lock.break`` (also an
exclusive create): the taker re-reads the lock, checks it is still the same
stale one (same token), removes it and creates its own with ``O_EXCL``, so of
any number of processes that find it stale at once exactly one ends up the
owner; the others then see a live owner and are refused.
"""

from __future__ import annotations

import json
import os
import socket
import threading
import time
import uuid
from pathlib import Path

from pipeline.errors import UserError

LOCK_NAME = "job.lock"
# seconds between renewals of a live owner's lease
LEASE_S = 5.0
# a lease older than this (six periods) is a stopped owner's, on any host
STALE_AFTER_S = 6 * LEASE_S
# a break lock older than this was left by a taker that died while taking over
BREAK_STALE_S = 10.0
# two start times of one process read through psutil differ by rounding only
_START_TOLERANCE_S = 0.05


def process_start(pid: int) -> float | None:
    """Start time of process ``pid`` (seconds since the epoch), or None if there is none (or a zombie)."""
    import psutil

    try:
        p = psutil.Process(pid)
        if p.status() == psutil.STATUS_ZOMBIE:
            return None
        return p.create_time()
    except psutil.NoSuchProcess:
        return None
    except psutil.AccessDenied:  # another user's process: it exists, start time unknown
        return float("nan")


def _identity(command: str) -> dict:
    pid = os.getpid()
    return {"host": socket.gethostname(), "pid": pid, "start": process_start(pid), "command": command,
            "claimed": time.time(), "token": uuid.uuid4().hex, "lease_s": LEASE_S}


def read_lock(path: Path) -> dict | None:
    """The owner record of lock file ``path`` with ``renewed`` (its mtime) added; None if there is none.

    A lock file that exists but does not parse (its owner died between the
    create and the write) reads as ``{"token": None}`` with its mtime, and is
    judged by its lease alone.
    """
    try:
        with open(path, "rb") as f:
            text = f.read()
            renewed = os.fstat(f.fileno()).st_mtime
    except FileNotFoundError:
        return None
    try:
        info = json.loads(text)
        if not isinstance(info, dict):
            raise ValueError
    except ValueError:
        info = {"token": None}
    info["renewed"] = renewed
    return info


def is_alive(info: dict, now: float | None = None) -> bool:
    """Whether the owner recorded in ``info`` (from :func:`read_lock`) still works on the job."""
    now = time.time() if now is None else now
    if info.get("host") == socket.gethostname() and isinstance(info.get("pid"), int):
        start = process_start(info["pid"])
        if start is None:
            return False
        recorded = info.get("start")
        if start != start or not isinstance(recorded, (int, float)):  # unknown: trust the lease
            return now - info["renewed"] < STALE_AFTER_S
        return abs(start - recorded) <= _START_TOLERANCE_S  # else the PID was reused
    return now - info["renewed"] < STALE_AFTER_S


class JobLock:
    """The lock of one job directory's ``state/`` folder (see the module docstring)."""

    def __init__(self, state: Path):
        self.path = Path(state) / LOCK_NAME
        self.token = None
        self._stop = None
        self._thread = None

    # ------------------------------------------------------------------
    def owner(self) -> dict | None:
        """The recorded owner with ``alive`` and ``lease_age`` (s) added, or None if the job is not locked."""
        info = read_lock(self.path)
        if info is None:
            return None
        info["alive"] = is_alive(info)
        info["lease_age"] = max(0.0, time.time() - info["renewed"])
        return info

    def claim(self, command: str, root) -> dict:
        """Make this process the job's owner and start renewing its lease; raise UserError if a live owner holds it."""
        if self.token is not None:
            raise RuntimeError(f"{self.path}: this lock is already held by this process")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        me = _identity(command)
        for _ in range(100):
            if self._create(me):
                self.token = me["token"]
                self._start_renewing()
                return me
            info = read_lock(self.path)
            if info is None:
                continue  # released in between: try again
            if is_alive(info):
                raise UserError(_busy_message(root, info))
            self._break(info)
        raise UserError(f"{self.path}: could not take over the job lock (another process keeps breaking it)")

    def release(self):
        """Stop renewing and remove the lock if it is still this process's."""
        if self._stop is not None:
            self._stop.set()
            self._thread.join()
            self._stop = self._thread = None
        token, self.token = self.token, None
        if token is None:
            return
        info = read_lock(self.path)
        if info and info.get("token") == token:
            try:
                self.path.unlink()
            except FileNotFoundError:
                pass

    # ------------------------------------------------------------------
    def _create(self, me: dict) -> bool:
        try:
            fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            return False
        with os.fdopen(fd, "w") as f:
            json.dump(me, f)
            f.flush()
            os.fsync(f.fileno())
        return True

    def _break(self, stale: dict):
        """Remove the stale lock ``stale`` (as read), if no one else does it at the same time."""
        brk = self.path.with_name(LOCK_NAME + ".break")
        try:
            fd = os.open(brk, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                if time.time() - brk.stat().st_mtime > BREAK_STALE_S:
                    brk.unlink()
            except FileNotFoundError:
                pass
            time.sleep(0.01)  # another taker is at work: look again after it
            return
        os.close(fd)
        try:
            again = read_lock(self.path)
            if again is not None and again.get("token") == stale.get("token") and not is_alive(again):
                self.path.unlink()
        finally:
            brk.unlink()

    def _start_renewing(self):
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._renew, args=(self._stop, self.token), daemon=True,
                                        name="job-lock-lease")
        self._thread.start()

    def _renew(self, stop: threading.Event, token: str):
        while not stop.wait(LEASE_S):
            info = read_lock(self.path)
            if not info or info.get("token") != token:
                return  # taken over (this process was judged stopped): nothing of ours to renew
            try:
                os.utime(self.path)
            except OSError:
                pass  # a storage hiccup: the next period tries again


def _busy_message(root, info: dict) -> str:
    where = f"pid {info.get('pid')} on {info.get('host')}"
    age = time.time() - info["renewed"]
    return (f"{root}: job is already running ({where}, lease renewed {age:.0f}s ago); wait for it, or stop it and "
            f"resume; a lock whose lease is older than {STALE_AFTER_S:.0f}s is taken over")
