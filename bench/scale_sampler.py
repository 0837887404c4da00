"""psutil samples of a job's process tree: RSS, CPU time and storage bytes (accounting: ``bench.scale``)."""

from __future__ import annotations

import time

import psutil

STATUS_POLL_S = 0.02
IO_KEYS = ("read", "write", "rchar", "wchar")


def io_of(counters) -> dict:
    """psutil's io_counters as {read, write, rchar, wchar} bytes."""
    return {"read": counters.read_bytes, "write": counters.write_bytes, "rchar": counters.read_chars,
            "wchar": counters.write_chars}


class ProcRecord:
    """The last sample of one process of the tree."""

    def __init__(self, proc, create):
        self.proc, self.create, self.ppid, self.what = proc, create, None, "?"
        self.cpu = 0.0
        self.io = dict.fromkeys(IO_KEYS, 0)
        self.alive, self.absorbed, self.outlived = True, False, False


class TreeSampler:
    """psutil samples of a process and its descendants."""

    def __init__(self, root_pid: int):
        self.root_pid = root_pid
        self.records: dict[int, ProcRecord] = {}
        self.max_procs = 0

    def _processes(self) -> list:
        try:
            root = psutil.Process(self.root_pid)
            procs = [root] + root.children(recursive=True)
        except psutil.Error:
            procs = []
        listed = {p.pid for p in procs}
        # a descendant whose parent died is reparented out of the tree: follow it by pid
        return procs + [r.proc for pid, r in self.records.items() if r.alive and pid not in listed]

    def _record_of(self, p) -> ProcRecord:
        rec = self.records.get(p.pid)
        create = p.create_time()
        if rec is None or rec.create != create:
            if rec is not None:
                rec.alive = False
            rec = self.records[p.pid] = ProcRecord(p, create)
        return rec

    def sample(self) -> dict:
        """One sample of the tree: summed RSS, process count, CPU and I/O totals."""
        seen, rss = set(), 0
        for p in self._processes():
            try:
                rec = self._record_of(p)
                with p.oneshot():
                    if rec.ppid is None:
                        rec.ppid = p.ppid()
                        rec.what = " ".join(p.cmdline()[:4])[:120] or p.name()
                    cpu = p.cpu_times()
                    mem = p.memory_info().rss
                    io = p.io_counters()
            except (psutil.ZombieProcess, psutil.AccessDenied):  # exited, not yet reaped: keeps its last sample
                seen.add(p.pid)
                continue
            except psutil.NoSuchProcess:
                continue
            rec.cpu = cpu.user + cpu.system
            rec.io = io_of(io)
            rss += mem
            seen.add(p.pid)
        for pid, rec in self.records.items():
            if rec.alive and pid not in seen:
                rec.alive = False
                parent = self.records.get(rec.ppid)
                rec.absorbed = parent is not None and parent.alive and rec.ppid in seen
        self.max_procs = max(self.max_procs, len(seen))
        out = {"rss": rss, "procs": len(seen), "cpu": sum(r.cpu for r in self.records.values())}
        for k in IO_KEYS:
            out[k] = sum(r.io[k] for r in self.records.values() if not r.absorbed)
        return out

    def _outlived(self, root) -> list[ProcRecord]:
        """Descendants still running once the root is reaped; those gone since the last sample are absorbed."""
        outlived = []
        for rec in self.records.values():
            if rec is root or not rec.alive:
                continue
            if rec.proc.is_running():
                rec.outlived = True
                outlived.append(rec)
            else:
                # gone between the last sample and the driver's exit: reaped by its
                # parent (multiprocessing and dask join their children) if that is in the tree
                rec.alive = False
                rec.absorbed = rec.ppid in self.records
        return outlived

    @staticmethod
    def _follow(outlived: list[ProcRecord], grace: float) -> None:
        deadline = time.time() + grace
        while any(r.alive for r in outlived) and time.time() < deadline:
            for rec in [r for r in outlived if r.alive]:
                try:
                    with rec.proc.oneshot():
                        cpu, io = rec.proc.cpu_times(), rec.proc.io_counters()
                    rec.cpu = cpu.user + cpu.system
                    rec.io = io_of(io)
                except psutil.Error:
                    rec.alive = False
                if rec.alive and not rec.proc.is_running():
                    rec.alive = False
            time.sleep(STATUS_POLL_S)

    def finish(self, root_cpu: float, root_io: dict, grace: float = 5.0) -> dict:
        """Exact totals once the root is reaped: its rusage and I/O, plus processes it did not reap.

        Descendants still running then were reparented out of the tree: they are
        followed for up to ``grace`` s, and their last sample counts.
        """
        root = self.records.get(self.root_pid)
        if root is not None:
            root.alive = False
        outlived = self._outlived(root)
        self._follow(outlived, grace)
        others = [rec for rec in self.records.values() if rec is not root and not rec.absorbed]
        totals = {
            "cpu": root_cpu + sum(rec.cpu for rec in others),
            "procs": len(self.records),
            "outlived": [f"{r.proc.pid} ({r.what}){' still running' if r.alive else ''}" for r in outlived],
            "processes": [f"{pid}: {r.what}" for pid, r in self.records.items()],
        }
        for k in IO_KEYS:
            totals[k] = root_io.get(k, 0) + sum(rec.io[k] for rec in others)
        return totals
