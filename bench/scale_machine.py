"""The machine and its disk, as ``bench.scale`` reports them (Linux: ``/proc``, ``posix_fadvise``)."""

from __future__ import annotations

import datetime
import importlib.metadata
import os
import platform
import re
import time
from pathlib import Path

import click
import psutil

from bench.report import cpu_model, git_commit

PACKAGES = ("numba", "numpy", "zarr", "dask", "distributed", "psutil")


def parse_size(text: str) -> int:
    """'2GiB', '256MiB', '64M' (binary), '1GB' (decimal) or plain bytes."""
    m = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*([KMGT]?)(i?B?)\s*", text, re.IGNORECASE)
    if not m:
        raise click.BadParameter(f"not a size: {text!r} (examples: 2GiB, 256MiB, 1000000)")
    number, prefix, suffix = float(m[1]), m[2].upper(), m[3].lower()
    base = 1000 if suffix == "b" and prefix else 1024
    return int(number * base ** " KMGT".index(prefix or " "))


def proc_io(pid="self") -> dict:
    """/proc/PID/io as a dict of ints."""
    with open(f"/proc/{pid}/io") as f:
        return {k: int(v) for k, v in (line.split(":") for line in f if ":" in line)}


def filesystem_of(path: Path) -> dict:
    """Mount point, device and type of the file system holding ``path``."""
    path = path.resolve()
    best = {"mount": "?", "device": "?", "type": "?"}
    try:
        with open("/proc/mounts") as f:
            for line in f:
                dev, mnt, fstype = line.split()[:3]
                mnt = re.sub(r"\\(\d{3})", lambda m: chr(int(m[1], 8)), mnt)
                if (path == Path(mnt) or Path(mnt) in path.parents) and len(mnt) >= len(best["mount"].rstrip("?")):
                    best = {"mount": mnt, "device": dev, "type": fstype}
    except OSError:
        pass
    return best


def package_versions() -> dict:
    versions = {}
    for pkg in PACKAGES:
        try:
            versions[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            versions[pkg] = "not installed"
    return versions


def machine_info(out: Path, job_command) -> dict:
    return {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "host": platform.node(),
        "platform": platform.platform(),
        "cpu": cpu_model(),
        "logical_cpus": os.cpu_count(),
        "usable_cpus": len(os.sched_getaffinity(0)),
        "physical_cores": psutil.cpu_count(logical=False),
        "ram_bytes": psutil.virtual_memory().total,
        "python": platform.python_version(),
        "versions": package_versions(),
        "filesystem": filesystem_of(out),
        "nice": os.getpriority(os.PRIO_PROCESS, 0),
        "load_average": os.getloadavg(),
        "git": git_commit(),
        "job_command": " ".join(job_command),
    }


def _timed_write(path: Path, data: bytes, blocks: int) -> float:
    """Write ``blocks`` copies of ``data`` to ``path`` and fsync; seconds from open to fsync.  Pages dropped after."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        t0 = time.perf_counter()
        for _ in range(blocks):
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
        os.fsync(fd)
        seconds = time.perf_counter() - t0
        os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
    finally:
        os.close(fd)
    return seconds


def _timed_read(path: Path, block: int) -> tuple[float, int]:
    """Read ``path`` back in blocks after dropping its pages; (seconds, bytes)."""
    buf = memoryview(bytearray(block))
    with open(path, "rb", buffering=0) as f:
        os.posix_fadvise(f.fileno(), 0, 0, os.POSIX_FADV_DONTNEED)
        t0 = time.perf_counter()
        got = 0
        while n := f.readinto(buf):
            got += n
        return time.perf_counter() - t0, got


def measure_disk(folder: Path, nbytes: int, block: int) -> dict:
    """Sequential write (+fsync) and cold read bandwidth of a file in ``folder``."""
    path = folder / f".disk-bandwidth-{os.getpid()}.tmp"
    blocks = max(1, nbytes // block)
    nbytes = blocks * block
    data = os.urandom(block)  # incompressible, made before the clock starts
    io0 = proc_io()
    try:
        t_write = _timed_write(path, data, blocks)
        io1 = proc_io()
        t_read, got = _timed_read(path, block)
        io2 = proc_io()
    finally:
        path.unlink(missing_ok=True)
    return {
        "bytes": nbytes,
        "block_bytes": block,
        "write_seconds": t_write,
        "read_seconds": t_read,
        "write_Bps": nbytes / t_write,
        "read_Bps": got / t_read,
        "storage_write_bytes": io1["write_bytes"] - io0["write_bytes"],
        "storage_read_bytes": io2["read_bytes"] - io1["read_bytes"],
        "file": str(path),
    }


def header_lines(machine, disk, disk_error) -> list[str]:
    """The machine, software, storage and disk bandwidth, one line each."""
    v = machine["versions"]
    fs = machine["filesystem"]
    lines = [
        f"date      {machine['date']}  (host {machine['host']}, git {machine['git']})",
        f"machine   {machine['platform']}; {machine['cpu']}; {machine['usable_cpus']} usable of {machine['logical_cpus']} "
        f"logical CPUs ({machine['physical_cores']} physical cores); RAM {machine['ram_bytes'] / 2**30:.1f} GiB; "
        f"load {machine['load_average'][0]:.2f}; nice {machine['nice']}",
        f"software  python {machine['python']}, numba {v['numba']}, numpy {v['numpy']}, zarr {v['zarr']}, dask {v['dask']}, "
        f"distributed {v['distributed']}, psutil {v['psutil']}",
        f"storage   {fs['type']} {fs['device']} mounted at {fs['mount']}",
        f"jobs      {machine['job_command']} run CFG --out JOBDIR",
    ]
    if not disk:
        return lines + [f"disk      not measured ({disk_error}): no I/O floor"]
    lines.append(
        f"disk      write {disk['write_Bps'] / 1e6:,.0f} MB/s ({disk['bytes'] / 2**20:,.0f} MiB in {disk['block_bytes'] / 2**20:.0f} MiB "
        f"blocks + fsync, {disk['write_seconds']:.2f} s); read {disk['read_Bps'] / 1e6:,.0f} MB/s after POSIX_FADV_DONTNEED "
        f"({disk['read_seconds']:.2f} s; {100 * disk['storage_read_bytes'] / disk['bytes']:.0f}% of it from storage, "
        f"/proc/self/io)"
    )
    if disk["storage_read_bytes"] < 0.9 * disk["bytes"]:
        lines.append("          warning: the page cache kept part of the file; the read figure is partly memory speed")
    return lines
