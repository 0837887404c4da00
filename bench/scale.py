"""The headline experiment: how each stage scales with N and R, against this machine's disk.

    python bench/scale.py --living-room --scales 1/8,1/4,1/2,1 --radius 30 \\
        --radii 10,15,20,30 --radii-scale 1/8 --compare-scale 1/8 --out bench/out/scale
    python bench/scale.py --config configs/cornell_box/cornell_box.toml --resolution 48 --radius 12

Every job runs as its own ``radiosity run --config CFG --out JOBDIR`` subprocess
(fresh job directory) and prints one table per run, one row per stage.  What is
measured, and how (nothing printed is assumed or copied from elsewhere):

* **Disk** (``--no-disk`` skips it): in the ``--out`` file system, a file of
  ``--disk-bytes`` is written in blocks of ``--disk-block-mib`` random bytes and
  fsynced; open to fsync is timed (write MB/s).  The file's pages are then
  dropped with ``posix_fadvise(POSIX_FADV_DONTNEED)`` and it is read back in the
  same blocks, timed (read MB/s), and deleted.  ``/proc/self/io`` read_bytes
  over the read tells how much of it really came from storage (printed).
* **Process tree**: every ``--interval`` s (0.1) psutil reads the driver and all
  of its descendants (the dask workers): RSS (summed over the tree: pages shared
  between processes count once per process), user+system CPU time and
  ``/proc/PID/io`` read_bytes / write_bytes (bytes that went to or came from the
  storage layer; page-cache hits are not reads).  A process that has exited
  keeps its last sample.  The kernel adds a reaped child's I/O to its parent's
  counters, so a child that vanished while its parent in the tree was alive
  drops out of the I/O sum (its parent now carries it).  At the end the driver
  is reaped with ``wait4``: its rusage (user+sys of the driver and every
  descendant reaped inside the tree) and the change in this script's own
  ``/proc/self/io`` across the reap (the driver's counters, which by then hold
  its reaped descendants') give exact totals; what the samples missed (the last
  < 0.1 s of each process) is printed as the "unsampled tail" and falls in the
  last row.  A descendant still alive after the driver exited is reported.
* **Stage boundaries**: the job writes ``state/status.json`` (polled every
  0.02 s; absent or half-written files are skipped) and, at the end,
  ``timings.json`` with each stage's exact wall time.  Voxelize starts at the
  ``updated`` time of the first "voxelize" status; voxelize, cluster start and
  visibility follow from their timings.  Render starts at the ``updated`` time
  of the "render" status if a poll saw it, else at the mtime of
  ``radiosity/B/zarr.json`` (the last write of the propagate stage); propagate
  ends there and its timing gives its start.  The rows marked ``*`` are the time
  between the job's own timers: start-up (interpreter, imports, config), the
  LocalCluster's close between visibility and propagate, and exit (store scan,
  timings.json, shutdown); they add up to the whole command's wall time.  CPU
  and bytes of a stage are the tree totals interpolated at its boundaries; its
  peak RSS is the largest sample inside it (``~``: no sample fell inside, the
  two around it are used).  A failed job has no timings.json: its samples are
  attributed to the stage status.json showed at the time.
* **I/O floor** of a stage: bytes written / write bandwidth + bytes read / read
  bandwidth, both measured above; wall/floor says how far the stage is from
  being bound by storage.  Reads served by the page cache cost no floor: the
  script does not drop caches (that needs root and disturbs other work).
* **Store**: ``du`` (allocated blocks) and apparent size of ``store.zarr``, and of
  ``visibility/`` in it; N from ``voxels/ijk``, |Sigma_R| from
  ``directions/offset`` (their ``zarr.json`` shapes); sweeps from the
  ``radiosity/B`` attribute "iterations", seconds per sweep from
  ``state/checkpoint.json`` (the job times each sweep); lines traced from the
  job's own log line; shard seconds from the shard markers.
* **Scaling**: visibility wall time against N at fixed R (``--scales`` or
  ``--resolutions``) and against |Sigma_R| at fixed scale (``--radii``), with the
  least-squares slope of log t on log x.
* **Comparison** (``--compare``, ``--compare-scale``): the same scene with
  ``[visibility] method = "walk"`` and ``"parallel"``, side by side, the ratio
  of their times and the largest difference of their B.  ``"parallel"`` does
  not run Gauss-Seidel, so both runs set ``[propagation] method = "jacobi"``
  unless ``--compare-propagation config``.  A config loader that does not know
  the key makes the walk run use the default (the walk) and the parallel run
  fail with the loader's message.

Linux only (``/proc``, ``wait4``, ``posix_fadvise``).  Scene configs are never edited: each run gets a copy in ``OUT/configs/`` with
its overrides (resolution, R, methods) and absolute mesh paths.  The living
room comes from ``configs/living_room/make_living_room.py --scale S --out DIR``.
Results go to ``OUT/results.json`` (after every run) and ``OUT/results.md``;
per-run sample timelines to ``OUT/timelines/``, job logs to ``OUT/logs/``.
"""

from __future__ import annotations

import datetime
import importlib.metadata
import json
import math
import os
import platform
import re
import resource
import shutil
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import click
import numpy as np
import psutil

ROOT = Path(__file__).resolve().parents[1]
GENERATOR = ROOT / "configs" / "living_room" / "make_living_room.py"
STATUS_POLL_S = 0.02
# stages in the order job.py runs them; the first three are chained from the
# voxelize start, the last two end at the render start / begin there
FORWARD = ("voxelize", "cluster_start", "visibility")
BACKWARD = ("propagate", "render")
LABELS = {
    "startup": "startup *",
    "voxelize": "voxelize",
    "cluster_start": "cluster start",
    "cluster_close": "cluster close *",
    "visibility": "visibility",
    "propagate": "propagate",
    "render": "render",
    "exit": "exit *",
    "total": "total (command)",
}


# ----------------------------------------------------------------------------
# small parsers


def parse_size(text: str) -> int:
    """'2GiB', '256MiB', '64M' (binary), '1GB' (decimal) or plain bytes."""
    m = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*([KMGT]?)(i?B?)\s*", text, re.IGNORECASE)
    if not m:
        raise click.BadParameter(f"not a size: {text!r} (examples: 2GiB, 256MiB, 1000000)")
    number, prefix, suffix = float(m[1]), m[2].upper(), m[3].lower()
    base = 1000 if suffix == "b" and prefix else 1024
    return int(number * base ** " KMGT".index(prefix or " "))


def parse_list(text, kind, what):
    if text is None:
        return []
    try:
        return [kind(x) for x in text.replace(" ", "").split(",") if x]
    except (ValueError, ZeroDivisionError):
        raise click.BadParameter(f"{what}: not a comma-separated list: {text!r}") from None


def fraction_label(s: Fraction) -> str:
    return str(s.numerator) if s.denominator == 1 else f"{s.numerator}/{s.denominator}"


# ----------------------------------------------------------------------------
# machine and disk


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


def machine_info(out: Path, job_command) -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    versions = {}
    for pkg in ("numba", "numpy", "zarr", "dask", "distributed", "psutil"):
        try:
            versions[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            versions[pkg] = "not installed"

    def git(*args):
        try:
            return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    head = git("rev-parse", "--short", "HEAD")
    return {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "host": platform.node(),
        "platform": platform.platform(),
        "cpu": cpu,
        "logical_cpus": os.cpu_count(),
        "usable_cpus": len(os.sched_getaffinity(0)),
        "physical_cores": psutil.cpu_count(logical=False),
        "ram_bytes": psutil.virtual_memory().total,
        "python": platform.python_version(),
        "versions": versions,
        "filesystem": filesystem_of(out),
        "nice": os.getpriority(os.PRIO_PROCESS, 0),
        "load_average": os.getloadavg(),
        "git": (head + (" + uncommitted changes" if git("status", "--porcelain") else "")) if head else "unknown",
        "job_command": " ".join(job_command),
    }


def measure_disk(folder: Path, nbytes: int, block: int) -> dict:
    """Sequential write (+fsync) and cold read bandwidth of a file in ``folder``."""
    path = folder / f".disk-bandwidth-{os.getpid()}.tmp"
    blocks = max(1, nbytes // block)
    nbytes = blocks * block
    data = os.urandom(block)  # incompressible, made before the clock starts
    io0 = proc_io()
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            t0 = time.perf_counter()
            for _ in range(blocks):
                view = memoryview(data)
                while view:
                    view = view[os.write(fd, view):]
            os.fsync(fd)
            t_write = time.perf_counter() - t0
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        finally:
            os.close(fd)
        io1 = proc_io()
        buf = memoryview(bytearray(block))
        with open(path, "rb", buffering=0) as f:
            os.posix_fadvise(f.fileno(), 0, 0, os.POSIX_FADV_DONTNEED)
            t0 = time.perf_counter()
            got = 0
            while n := f.readinto(buf):
                got += n
            t_read = time.perf_counter() - t0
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


# ----------------------------------------------------------------------------
# config copies


def _toml_key(k):
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} values to TOML")


def _is_table_array(v):
    return isinstance(v, list) and v and all(isinstance(x, dict) for x in v)


def dump_toml(doc: dict) -> str:
    """A small TOML writer for what tomllib reads from a job config."""
    lines = []

    def emit(path, table, array=False):
        if path:
            name = ".".join(_toml_key(k) for k in path)
            lines.extend(["", f"[[{name}]]" if array else f"[{name}]"])
        for k, v in table.items():
            if not isinstance(v, dict) and not _is_table_array(v):
                lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
        for k, v in table.items():
            if isinstance(v, dict):
                emit(path + [k], v)
            elif _is_table_array(v):
                for item in v:
                    emit(path + [k], item, array=True)

    emit([], doc)
    return "\n".join(lines).lstrip("\n") + "\n"


def config_copy(source: Path, dest: Path, overrides: dict) -> Path:
    """Write ``source`` with ``overrides`` {(table, key): value} to ``dest``; mesh paths made absolute."""
    doc = tomllib.loads(source.read_text())
    for obj in doc.get("objects", []):
        if isinstance(obj, dict) and isinstance(obj.get("mesh"), str) and not Path(obj["mesh"]).is_absolute():
            obj["mesh"] = str((source.parent / obj["mesh"]).resolve())
    for (table, key), value in overrides.items():
        doc.setdefault(table, {})[key] = value
    text = dump_toml(doc)
    if tomllib.loads(text) != doc:
        raise RuntimeError(f"{dest}: the TOML writer did not round-trip {source}")
    what = ", ".join(f"[{t}] {k} = {_toml_value(v)}" for (t, k), v in overrides.items()) or "no overrides"
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text(f"# written by bench/scale.py from {source}: {what}; mesh paths made absolute\n\n" + text)
    return dest


def check_config(path: Path):
    """The loader's error message for ``path``, or None if it loads."""
    from pipeline.config import ConfigError, load_config

    try:
        load_config(path)
    except ConfigError as err:
        return str(err)
    return None


def living_room_config(scale: Fraction, out: Path) -> Path:
    if not GENERATOR.is_file():
        raise click.ClickException(f"{GENERATOR} does not exist (yet): use --config PATH")
    folder = out / "scenes" / f"living_room-s{fraction_label(scale).replace('/', '_')}"
    cmd = [sys.executable, str(GENERATOR), "--scale", fraction_label(scale), "--out", str(folder)]
    started = time.time() - 1.0
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if proc.returncode:
        raise click.ClickException(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stdout}{proc.stderr}")
    tomls = [p for p in folder.glob("*.toml") if p.stat().st_mtime >= started]
    if len(tomls) != 1:
        raise click.ClickException(f"{folder}: expected the generator to write one TOML config, found {[p.name for p in tomls]}")
    return tomls[0]


# ----------------------------------------------------------------------------
# sampling a process tree


class _Proc:
    def __init__(self, proc, create):
        self.proc, self.create, self.ppid, self.what = proc, create, None, "?"
        self.cpu = 0.0
        self.io = {"read": 0, "write": 0, "rchar": 0, "wchar": 0}
        self.alive, self.absorbed, self.outlived = True, False, False


class TreeSampler:
    """psutil samples of a process and its descendants (accounting: see the module docstring)."""

    def __init__(self, root_pid: int):
        self.root_pid = root_pid
        self.records: dict[int, _Proc] = {}
        self.max_procs = 0

    def sample(self) -> dict:
        try:
            root = psutil.Process(self.root_pid)
            procs = [root] + root.children(recursive=True)
        except psutil.Error:
            procs = []
        listed = {p.pid for p in procs}
        # a descendant whose parent died is reparented out of the tree: follow it by pid
        procs += [r.proc for pid, r in self.records.items() if r.alive and pid not in listed]
        seen, rss = set(), 0
        for p in procs:
            rec = self.records.get(p.pid)
            try:
                create = p.create_time()
                if rec is None or rec.create != create:
                    if rec is not None:
                        rec.alive = False
                    rec = self.records[p.pid] = _Proc(p, create)
                with p.oneshot():
                    if rec.ppid is None:
                        rec.ppid = p.ppid()
                        rec.what = " ".join(p.cmdline()[:4])[:120] or p.name()
                    cpu = p.cpu_times()
                    mem = p.memory_info().rss
                    io = p.io_counters()
            except psutil.ZombieProcess:  # exited, not yet reaped: keeps its last sample
                seen.add(p.pid)
                continue
            except psutil.NoSuchProcess:
                continue
            except psutil.AccessDenied:
                seen.add(p.pid)
                continue
            rec.cpu = cpu.user + cpu.system
            rec.io = {"read": io.read_bytes, "write": io.write_bytes, "rchar": io.read_chars, "wchar": io.write_chars}
            rss += mem
            seen.add(p.pid)
        for pid, rec in self.records.items():
            if rec.alive and pid not in seen:
                rec.alive = False
                parent = self.records.get(rec.ppid)
                rec.absorbed = parent is not None and parent.alive and rec.ppid in seen
        self.max_procs = max(self.max_procs, len(seen))
        out = {"rss": rss, "procs": len(seen), "cpu": sum(r.cpu for r in self.records.values())}
        for k in ("read", "write", "rchar", "wchar"):
            out[k] = sum(r.io[k] for r in self.records.values() if not r.absorbed)
        return out

    def finish(self, root_cpu: float, root_io: dict, grace: float = 5.0) -> dict:
        """Exact totals once the root is reaped: its rusage and I/O, plus processes it did not reap.

        Descendants still running then were reparented out of the tree: they are
        followed for up to ``grace`` s, and their last sample counts.
        """
        root = self.records.get(self.root_pid)
        if root is not None:
            root.alive = False
        outlived = []
        for pid, rec in self.records.items():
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
        deadline = time.time() + grace
        while any(r.alive for r in outlived) and time.time() < deadline:
            for rec in [r for r in outlived if r.alive]:
                try:
                    with rec.proc.oneshot():
                        cpu, io = rec.proc.cpu_times(), rec.proc.io_counters()
                    rec.cpu = cpu.user + cpu.system
                    rec.io = {"read": io.read_bytes, "write": io.write_bytes, "rchar": io.read_chars, "wchar": io.write_chars}
                except psutil.Error:
                    rec.alive = False
                if rec.alive and not rec.proc.is_running():
                    rec.alive = False
            time.sleep(STATUS_POLL_S)
        extra_cpu, extra_io = 0.0, dict.fromkeys(("read", "write", "rchar", "wchar"), 0)
        for rec in self.records.values():
            if rec is root:
                continue
            if not rec.absorbed:
                extra_cpu += rec.cpu
                for k in extra_io:
                    extra_io[k] += rec.io[k]
        totals = {
            "cpu": root_cpu + extra_cpu,
            "procs": len(self.records),
            "outlived": [f"{r.proc.pid} ({r.what}){' still running' if r.alive else ''}" for r in outlived],
            "processes": [f"{pid}: {r.what}" for pid, r in self.records.items()],
        }
        for k in extra_io:
            totals[k] = root_io.get(k, 0) + extra_io[k]
        return totals


def _read_status(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


# ----------------------------------------------------------------------------
# one job


def job_command():
    script = Path(sys.executable).parent / "radiosity"
    return [str(script)] if script.is_file() else [sys.executable, "-m", "pipeline.cli"]


def fresh_job_dir(job: Path):
    if job.exists():
        entries = {p.name for p in job.iterdir()}
        if entries and not entries & {"config.toml", "state", "store.zarr", "timings.json"}:
            raise click.ClickException(f"{job}: exists and is not a job directory; not deleting it")
        shutil.rmtree(job)
    job.parent.mkdir(parents=True, exist_ok=True)


def run_job(config: Path, job: Path, log: Path, interval: float, workers) -> dict:
    """Run one job as a subprocess and sample its process tree until it exits."""
    fresh_job_dir(job)
    log.parent.mkdir(parents=True, exist_ok=True)
    cmd = job_command() + ["run", str(config), "--out", str(job)] + (["--workers", str(workers)] if workers else [])
    status_path = job / "state" / "status.json"
    samples, anchors, load = [], {}, os.getloadavg()
    self0 = resource.getrusage(resource.RUSAGE_SELF)
    with open(log, "wb") as logf:
        t_start, p0 = time.time(), time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=ROOT)
    sampler = TreeSampler(proc.pid)
    stage, next_sample = None, 0.0
    try:
        while os.waitid(os.P_PID, proc.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is None:
            st = _read_status(status_path)
            if st and st.get("updated", 0) >= t_start and isinstance(st.get("stage"), str):
                stage = st["stage"]
                anchors.setdefault(stage, st["updated"])
            now = time.time()
            if now >= next_sample:
                samples.append({"t": now, "stage": stage, **sampler.sample()})
                next_sample = now + interval
            time.sleep(STATUS_POLL_S)
    except KeyboardInterrupt:
        proc.wait()  # the job got the Ctrl-C too and stops cleanly
        raise
    io_before = proc_io()
    _, wait_status, usage = os.wait4(proc.pid, 0)
    io_after = proc_io()
    t_end, wall = time.time(), time.perf_counter() - p0
    proc.returncode = os.waitstatus_to_exitcode(wait_status)
    self1 = resource.getrusage(resource.RUSAGE_SELF)
    root_io = {
        "read": io_after["read_bytes"] - io_before["read_bytes"],
        "write": io_after["write_bytes"] - io_before["write_bytes"],
        "rchar": io_after["rchar"] - io_before["rchar"],
        "wchar": io_after["wchar"] - io_before["wchar"],
    }
    totals = sampler.finish(usage.ru_utime + usage.ru_stime, root_io)
    totals["max_rss_one_process"] = usage.ru_maxrss * 1024  # wait4: the largest single process
    totals["max_procs_sampled"] = sampler.max_procs
    return {
        "command": cmd,
        "rc": proc.returncode,
        "t_start": t_start,
        "t_end": t_end,
        "wall": wall,
        "samples": samples,
        "anchors": anchors,
        "totals": totals,
        "load_before": load,
        "monitor_cpu": (self1.ru_utime + self1.ru_stime) - (self0.ru_utime + self0.ru_stime),
    }


def stage_intervals(raw: dict, job: Path, timings: dict | None):
    """[(stage, t0, t1)] covering [t_start, t_end], and how the boundaries were found."""
    t_start, t_end, anchors = raw["t_start"], raw["t_end"], raw["anchors"]
    seconds = (timings or {}).get("seconds", {})
    if "voxelize" in anchors and seconds:
        out, how = [("startup", t_start, anchors["voxelize"])], ["voxelize start: status.json"]
        t = anchors["voxelize"]
        for name in FORWARD:
            if name in seconds:
                out.append((name, t, t + seconds[name]))
                t += seconds[name]
        b_meta = job / "store.zarr" / "radiosity" / "B" / "zarr.json"
        if "render" in anchors:
            render0 = anchors["render"]
            how.append("render start: status.json")
        elif b_meta.is_file():
            render0 = b_meta.stat().st_mtime
            how.append("render start: mtime of radiosity/B/zarr.json")
        else:
            render0 = None
        if render0 is not None and all(k in seconds for k in BACKWARD):
            prop0 = render0 - seconds["propagate"]
            out.append(("cluster_close", t, max(t, prop0)))
            out += [("propagate", prop0, render0), ("render", render0, render0 + seconds["render"])]
            t = render0 + seconds["render"]
        else:
            for name in BACKWARD:
                if name in seconds:
                    out.append((name, t, t + seconds[name]))
                    t += seconds[name]
        out.append(("exit", t, max(t, t_end)))
        unplaced = sorted(set(seconds) - set(FORWARD) - set(BACKWARD))
        if unplaced:
            how.append(f"timed but not placed (their time is in the rows around them): {', '.join(unplaced)}")
        return out, "; ".join(how) + "; the rest from timings.json"
    # no timings (a failed job): the stage status.json showed at each sample
    out, cur, t0 = [], "startup", t_start
    for s in raw["samples"]:
        name = s["stage"] or "startup"
        if name != cur:
            out.append((cur, t0, s["t"]))
            cur, t0 = name, s["t"]
    out.append((cur, t0, t_end))
    return out, "no timings.json: stages as status.json showed them at each sample"


def summarize_stages(raw, intervals, timings, disk):
    samples = raw["samples"]
    totals = raw["totals"]
    ts = np.array([raw["t_start"]] + [s["t"] for s in samples] + [raw["t_end"]])
    series = {}
    for k in ("cpu", "read", "write", "rchar", "wchar"):
        v = np.array([0.0] + [s[k] for s in samples] + [max(totals[k], samples[-1][k] if samples else 0)], float)
        series[k] = np.maximum.accumulate(v)
    rss_t = np.array([s["t"] for s in samples])
    rss = np.array([s["rss"] for s in samples], float)
    seconds = (timings or {}).get("seconds", {})
    rows = []
    for name, a, b in intervals:
        row = {"stage": name, "t0": a, "t1": b, "wall": seconds.get(name, b - a), "timed": name in seconds}
        for k, v in series.items():
            row[k] = float(np.interp(b, ts, v) - np.interp(a, ts, v))
        inside = (rss_t >= a) & (rss_t <= b)
        row["samples"] = int(inside.sum())
        if inside.any():
            row["peak_rss"], row["peak_rss_estimated"] = float(rss[inside].max()), False
        elif len(rss):
            around = [i for i in (np.searchsorted(rss_t, a) - 1, np.searchsorted(rss_t, b)) if 0 <= i < len(rss)]
            row["peak_rss"], row["peak_rss_estimated"] = (float(rss[around].max()) if around else None), True
        else:
            row["peak_rss"], row["peak_rss_estimated"] = None, True
        rows.append(row)
    total = {"stage": "total", "wall": raw["wall"], "timed": False, "samples": len(samples),
             "peak_rss": float(rss.max()) if len(rss) else None, "peak_rss_estimated": False}
    for k in series:
        total[k] = float(series[k][-1])
    rows.append(total)
    for row in rows:
        if disk:
            row["floor"] = row["write"] / disk["write_Bps"] + row["read"] / disk["read_Bps"]
            row["wall_over_floor"] = row["wall"] / row["floor"] if row["floor"] > 0 else None
    return rows


def _shape(store: Path, name: str):
    meta = _read_status(store / name / "zarr.json")
    return meta.get("shape") if meta else None


def _du(path: Path):
    """(allocated bytes, apparent bytes) of a file tree."""
    used = apparent = 0
    for folder, _, files in os.walk(path):
        for f in files:
            try:
                st = os.lstat(os.path.join(folder, f))
            except OSError:
                continue
            used += st.st_blocks * 512
            apparent += st.st_size
    return used, apparent


def inspect_job(job: Path, log: Path) -> dict:
    """What the job left behind: timings, sizes, N, |Sigma_R|, sweeps, shards, lines."""
    store = job / "store.zarr"
    info = {"timings": _read_status(job / "timings.json"), "status": _read_status(job / "state" / "status.json")}
    ijk, offsets, hits = _shape(store, "voxels/ijk"), _shape(store, "directions/offset"), _shape(store, "visibility/hits")
    info["N"] = ijk[0] if ijk else (info["timings"] or {}).get("voxels")
    info["directions"] = offsets[0] if offsets else None
    info["hits_shape"] = hits
    # the walk writes visibility/hits, the parallel lines other arrays: take them all
    info["visibility_arrays"], info["visibility_attrs"] = {}, {}
    for meta_path in sorted((store / "visibility").glob("*/zarr.json"), key=lambda q: q.parent.name != "hits"):
        meta = _read_status(meta_path) or {}
        if meta.get("node_type") == "array":
            info["visibility_arrays"][meta_path.parent.name] = meta.get("shape")
            attrs = meta.get("attributes", {})
            if "version" in attrs and not info["visibility_attrs"]:
                info["visibility_attrs"] = {k: v for k, v in attrs.items() if k not in ("doc", "dims", "units")}
    b_meta = _read_status(store / "radiosity" / "B" / "zarr.json") or {}
    battrs = b_meta.get("attributes", {})
    info["iterations"] = battrs.get("iterations")
    info["propagation_method"] = battrs.get("method")
    info["converged"] = battrs.get("converged")
    history = (_read_status(job / "state" / "checkpoint.json") or {}).get("history", [])
    info["sweep_seconds"] = [h["seconds"] for h in history if isinstance(h, dict) and "seconds" in h]
    info["store_du"], info["store_apparent"] = _du(store) if store.is_dir() else (None, None)
    info["visibility_du"] = _du(store / "visibility")[0] if (store / "visibility").is_dir() else None
    shard_seconds, trace_seconds = [], []
    for marker in (job / "state" / "visibility").glob("*/shard-*.done"):
        m = _read_status(marker)
        if m and "seconds" in m:
            shard_seconds.append(m["seconds"])
            if "trace_seconds" in m:
                trace_seconds.append(m["trace_seconds"])
    info["shard_seconds"] = shard_seconds
    # parallel lines: the part of a task before its chunks are written
    info["shard_trace_seconds"] = trace_seconds if len(trace_seconds) == len(shard_seconds) else []
    resolved = job / "config.toml"
    try:
        cfg = tomllib.loads(resolved.read_text())
        info["resolution"] = cfg.get("voxelization", {}).get("resolution")
        info["radius"] = cfg.get("visibility", {}).get("radius")
        info["visibility_method"] = cfg.get("visibility", {}).get("method")
    except (OSError, tomllib.TOMLDecodeError):
        pass
    try:
        text = log.read_text(errors="replace")
        m = re.search(r"^visibility .*?(\d+) lines", text, re.MULTILINE)
        info["lines"] = int(m[1]) if m else None
        info["log_tail"] = "\n".join(text.strip().splitlines()[-8:])
    except OSError:
        info["lines"], info["log_tail"] = None, ""
    return info


# ----------------------------------------------------------------------------
# what to run


@dataclass(frozen=True)
class Spec:
    """One job: a scene point, R and methods."""

    name: str
    point: str  # "scale 1/8" / "resolution 48" / "config"
    source: Path
    overrides: tuple  # ((table, key), value) pairs

    def overrides_dict(self):
        return dict(self.overrides)


def run_spec(spec: Spec, out: Path, interval, workers, disk, keep_store) -> dict:
    cfg = config_copy(spec.source, out / "configs" / f"{spec.name}.toml", spec.overrides_dict())
    result = {"name": spec.name, "point": spec.point, "source": str(spec.source), "config": str(cfg),
              "overrides": {f"[{t}] {k}": v for (t, k), v in spec.overrides}, "note": None}
    error = check_config(cfg)
    if error and "[visibility] method: unknown key" in error and spec.overrides_dict().get(("visibility", "method")) == "walk":
        # this checkout predates the key: its only visibility is the walk
        ov = {k: v for k, v in spec.overrides_dict().items() if k != ("visibility", "method")}
        cfg = config_copy(spec.source, cfg, ov)
        result["config"], result["note"] = str(cfg), "[visibility] method unknown to this checkout's loader: ran its default (the walk)"
        error = check_config(cfg)
    if error:
        result.update(rc=None, error=f"config rejected by pipeline.config: {error}")
        return result
    job, log = out / "jobs" / spec.name, out / "logs" / f"{spec.name}.log"
    raw = run_job(cfg, job, log, interval, workers)
    info = inspect_job(job, log)
    intervals, how = stage_intervals(raw, job, info["timings"])
    rows = summarize_stages(raw, intervals, info["timings"], disk)
    timeline = out / "timelines" / f"{spec.name}.json"
    timeline.parent.mkdir(parents=True, exist_ok=True)
    timeline.write_text(json.dumps({"t_start": raw["t_start"], "anchors": raw["anchors"], "samples": raw["samples"]}))
    result.update({k: v for k, v in raw.items() if k != "samples"})
    result["last_sample"] = raw["samples"][-1] if raw["samples"] else {"cpu": 0.0, "write": 0, "read": 0}
    result.update(info=info, stages=rows, boundaries=how, job_dir=str(job), log=str(log), timeline=str(timeline),
                  error=None if raw["rc"] == 0 else f"exit status {raw['rc']}; log {log}:\n{info['log_tail']}")
    if not keep_store and (job / "store.zarr").is_dir():
        shutil.rmtree(job / "store.zarr")
        result["store_deleted"] = True
    return result


# ----------------------------------------------------------------------------
# reporting


def _num(x, digits=2):
    if x is None:
        return "-"
    if abs(x) >= 100:
        return f"{x:,.0f}"
    return f"{x:.{digits}f}" if abs(x) >= 1 or x == 0 else f"{x:.{digits + 1}f}"


def _ratio(x):
    return "-" if x is None else (f"{x:.1e}" if x >= 1e4 else _num(x, 1))


def _mb(x):
    return "-" if x is None else f"{x / 1e6:,.1f}"


def _mib(x, estimated=False):
    return "-" if x is None else ("~" if estimated else "") + f"{x / 2**20:,.0f}"


def stage_table(result, md=False):
    info = result["info"]
    head = ["stage", "N", "|Sigma_R|", "wall s", "CPU s", "peak RSS MiB", "written MB", "read MB", "I/O floor s", "wall/floor"]
    if md:
        head = [h.replace("|Sigma_R|", "\\|Σ_R\\|") for h in head]
    rows = []
    for r in result["stages"]:
        floor = r.get("floor")
        rows.append([
            LABELS.get(r["stage"], r["stage"]), f"{info['N']:,}" if info["N"] else "-",
            f"{info['directions']:,}" if info["directions"] else "-", _num(r["wall"]), _num(r["cpu"]),
            _mib(r["peak_rss"], r["peak_rss_estimated"]), _mb(r["write"]), _mb(r["read"]),
            "-" if floor is None else f"{floor:.3f}", _ratio(r.get("wall_over_floor")),
        ])
    return format_table(head, rows, md)


def format_table(head, rows, md=False):
    if md:
        lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|"]
        return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])
    widths = [max(len(str(x)) for x in col) for col in zip(head, *rows)]
    fmt = lambda r: "  ".join(str(x).ljust(w) if i == 0 else str(x).rjust(w) for i, (x, w) in enumerate(zip(r, widths)))
    return "\n".join([fmt(head), "  ".join("-" * w for w in widths)] + [fmt(r) for r in rows])


def run_notes(result) -> list[str]:
    info, tot = result["info"], result["totals"]
    stages = {r["stage"]: r for r in result["stages"]}
    notes = []
    if info["store_du"] is not None:
        notes.append(
            f"store.zarr: {info['store_du'] / 1e6:,.1f} MB on disk (du), {info['store_apparent'] / 1e6:,.1f} MB apparent"
            + (f"; visibility/ {info['visibility_du'] / 1e6:,.1f} MB on disk" if info["visibility_du"] is not None else "")
            + ("; shapes " + ", ".join(f"visibility/{k} {tuple(v)}" for k, v in info["visibility_arrays"].items())
               if info["visibility_arrays"] else "")
        )
    if info["iterations"] is not None:
        sw = info["sweep_seconds"]
        text = f"propagation: {info['iterations']} sweeps ({info['propagation_method']}, radiosity/B attrs)"
        if sw:
            text += f", {np.mean(sw):.3f} s per sweep (state/checkpoint.json; min {min(sw):.3f}, max {max(sw):.3f})"
        if "propagate" in stages and info["iterations"]:
            text += f"; propagate wall / sweeps {stages['propagate']['wall'] / info['iterations']:.3f} s"
        notes.append(text)
    vis = []
    if info.get("lines"):
        vis.append(f"{info['lines']:,} lines (job log)")
        if "visibility" in stages:
            vis.append(f"{stages['visibility']['wall'] * 1e9 / info['lines']:.0f} ns wall per line")
    if info["shard_seconds"]:
        n = len(info["shard_seconds"])
        vis.append(f"{n} shard{'s' if n != 1 else ''}, {sum(info['shard_seconds']):.1f} s of tasks (shard markers)")
        if info.get("shard_trace_seconds"):
            traced = sum(info["shard_trace_seconds"])
            vis.append(f"{traced:.1f} s ({100 * traced / sum(info['shard_seconds']):.0f}%) of it before writing")
    if info["visibility_attrs"]:
        vis.append("store attrs " + ", ".join(f"{k} {v}" for k, v in info["visibility_attrs"].items() if k != "key"))
    if vis:
        notes.append("visibility: " + "; ".join(vis))
    sampled = next((r for r in result["stages"] if r["stage"] == "total"), None)
    last = result["last_sample"]
    notes.append(
        f"process tree: {tot['procs']} process(es) seen, up to {tot['max_procs_sampled']} at once; largest single process "
        f"{tot['max_rss_one_process'] / 2**20:,.0f} MiB (wait4). Exact at exit: CPU {tot['cpu']:.2f} s, written "
        f"{tot['write'] / 1e6:,.1f} MB, read {tot['read'] / 1e6:,.1f} MB; unsampled tail: CPU "
        f"{tot['cpu'] - last['cpu']:.2f} s, written {(tot['write'] - last['write']) / 1e6:,.1f} MB"
        + (f"; outlived the driver (followed up to 5 s): {', '.join(tot['outlived'])}" if tot["outlived"] else "")
    )
    if sampled:
        notes.append(
            f"syscall bytes (rchar/wchar, page cache included): read {sampled['rchar'] / 1e6:,.1f} MB, written "
            f"{sampled['wchar'] / 1e6:,.1f} MB"
        )
    notes.append(
        "rows marked * are time between the job's own stage timers (see bench/scale.py). "
        f"Stage boundaries: {result['boundaries']}. Load average before the run {result['load_before'][0]:.2f}; "
        f"this script's sampling used {result['monitor_cpu']:.2f} s CPU"
    )
    if result.get("note"):
        notes.append(result["note"])
    return notes


def run_header(result):
    info = result["info"]
    bits = [result["point"]] if result["point"].startswith("scale") else []
    if info.get("resolution") is not None:
        bits.append(f"resolution {info['resolution']}")
    if info.get("radius") is not None:
        bits.append(f"R {info['radius']:g}")
    if info.get("visibility_method"):
        bits.append(f"visibility {info['visibility_method']}")
    return f"{result['name']}: " + ", ".join(bits) + f"  (config {result['config']})"


def loglog_fit(xs, ys):
    pts = [(math.log(x), math.log(y)) for x, y in zip(xs, ys) if x and y and x > 0 and y > 0]
    if len({p[0] for p in pts}) < 2:
        return None
    lx, ly = np.array(pts).T
    slope, intercept = np.polyfit(lx, ly, 1)
    resid = ly - (slope * lx + intercept)
    ss = float(((ly - ly.mean()) ** 2).sum())
    return {"slope": float(slope), "r2": 1 - float((resid**2).sum()) / ss if ss > 0 else 1.0, "points": len(pts)}


def _stage(result, name, key="wall"):
    return next((r[key] for r in result.get("stages", []) if r["stage"] == name), None)


def scaling_section(title, results, xkey, md=False):
    """Visibility (and the others) against N or |Sigma_R|; returns (text, fits)."""
    ok = [r for r in results if r.get("rc") == 0]
    if not ok:
        return "", {}
    head = ["run", "N", "|Sigma_R|", "lines", "visibility s", "visibility CPU s", "propagate s", "total s", "store MB"]
    if md:
        head = [h.replace("|Sigma_R|", "\\|Σ_R\\|") for h in head]
    rows = [[r["name"], f"{r['info']['N']:,}", f"{r['info']['directions']:,}",
             f"{r['info']['lines']:,}" if r["info"].get("lines") else "-", _num(_stage(r, "visibility")),
             _num(_stage(r, "visibility", "cpu")), _num(_stage(r, "propagate")), _num(r["wall"]),
             _mb(r["info"]["store_du"])] for r in ok]
    xs = [r["info"]["N" if xkey == "N" else "directions"] for r in ok]
    fits = {
        "visibility_wall": loglog_fit(xs, [_stage(r, "visibility") for r in ok]),
        "visibility_cpu": loglog_fit(xs, [_stage(r, "visibility", "cpu") for r in ok]),
        "propagate_wall": loglog_fit(xs, [_stage(r, "propagate") for r in ok]),
        "store_du": loglog_fit(xs, [r["info"]["store_du"] for r in ok]),
    }
    xname = "N" if xkey == "N" else "|Sigma_R|"
    lines = [f"{title}", "", format_table(head, rows, md), ""]
    f = fits["visibility_wall"]
    if f:
        lines.append(
            f"least-squares slope of log(visibility wall s) on log({xname}): {f['slope']:.2f} (r^2 {f['r2']:.3f}, {f['points']} runs)"
        )
        others = [f"{k.replace('_', ' ')} {v['slope']:.2f}" for k, v in fits.items() if v and k != "visibility_wall"]
        lines.append(f"other slopes on log({xname}): " + ", ".join(others))
    else:
        lines.append(f"(fewer than two distinct {xname}: no slope)")
    return "\n".join(lines), fits


def compare_section(walk, par, md=False):
    lines = [f"visibility method: walk ({walk['name']}) against parallel ({par['name']})", ""]
    if par.get("rc") != 0 or walk.get("rc") != 0:
        for r, label in ((walk, "walk"), (par, "parallel")):
            if r.get("rc") != 0:
                lines.append(f"{label} failed: {r.get('error')}")
        return "\n".join(lines), None
    head = ["stage", "walk wall s", "parallel wall s", "walk/parallel", "walk CPU s", "parallel CPU s",
            "walk written MB", "parallel written MB"]
    rows = []
    for r in walk["stages"]:
        name = r["stage"]
        p = next((x for x in par["stages"] if x["stage"] == name), None)
        if p is None:
            continue
        rows.append([LABELS.get(name, name), _num(r["wall"]), _num(p["wall"]),
                     _num(r["wall"] / p["wall"]) if p["wall"] > 0 else "-", _num(r["cpu"]), _num(p["cpu"]),
                     _mb(r["write"]), _mb(p["write"])])
    lines.append(format_table(head, rows, md))
    vw, vp = _stage(walk, "visibility"), _stage(par, "visibility")
    ratio = vw / vp if vw and vp else None
    lines.append("")
    lines.append(f"visibility: walk {vw:.2f} s, parallel {vp:.2f} s: walk/parallel = {ratio:.2f}" if ratio else "visibility: -")
    versions = (walk["info"]["visibility_attrs"].get("version"), par["info"]["visibility_attrs"].get("version"))
    if versions[0] is not None and versions[0] == versions[1]:
        lines.append(f"warning: both stores carry visibility version {versions[0]!r}: is the parallel method wired into the stages?")
    diff = b_difference(Path(walk["job_dir"]), Path(par["job_dir"]))
    if diff:
        lines.append(f"B: max |B_parallel - B_walk| / max B_walk = {diff['max_rel']:.2e}, "
                     f"median per-voxel relative difference {diff['median_rel']:.2e} (N = {diff['n']:,})")
    return "\n".join(lines), {"visibility_walk_over_parallel": ratio, "B_difference": diff}


def b_difference(job_a: Path, job_b: Path):
    try:
        import zarr

        a = np.asarray(zarr.open_array(str(job_a / "store.zarr"), path="radiosity/B", mode="r")[...], np.float64)
        b = np.asarray(zarr.open_array(str(job_b / "store.zarr"), path="radiosity/B", mode="r")[...], np.float64)
    except Exception:
        return None
    if a.shape != b.shape or not a.size:
        return None
    top = float(np.abs(a).max()) or 1.0
    per = np.abs(b - a).max(axis=1) / np.maximum(np.abs(a).max(axis=1), 1e-30 * top)
    return {"max_rel": float(np.abs(b - a).max() / top), "median_rel": float(np.median(per)), "n": int(a.shape[0])}


def header_lines(machine, disk, disk_error):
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
    if disk:
        lines.append(
            f"disk      write {disk['write_Bps'] / 1e6:,.0f} MB/s ({disk['bytes'] / 2**20:,.0f} MiB in {disk['block_bytes'] / 2**20:.0f} MiB "
            f"blocks + fsync, {disk['write_seconds']:.2f} s); read {disk['read_Bps'] / 1e6:,.0f} MB/s after POSIX_FADV_DONTNEED "
            f"({disk['read_seconds']:.2f} s; {100 * disk['storage_read_bytes'] / disk['bytes']:.0f}% of it from storage, "
            f"/proc/self/io)"
        )
        if disk["storage_read_bytes"] < 0.9 * disk["bytes"]:
            lines.append("          warning: the page cache kept part of the file; the read figure is partly memory speed")
    else:
        lines.append(f"disk      not measured ({disk_error}): no I/O floor")
    return lines


def write_outputs(out: Path, doc: dict, sections_md: list[str]):
    (out / "results.json").write_text(json.dumps(doc, indent=1, default=str) + "\n")
    if sections_md is not None:
        (out / "results.md").write_text("\n\n".join(sections_md) + "\n")


# ----------------------------------------------------------------------------
# the command


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--config", "config", type=click.Path(exists=True, dir_okay=False, path_type=Path), help="a job config (TOML) to measure")
@click.option("--living-room", is_flag=True, help="the living room from configs/living_room/make_living_room.py")
@click.option("--scales", help="living room: voxel-count factors of the scale series [1/8,1/4,1/2,1]")
@click.option("--resolutions", help="--config: [voxelization] resolutions of the scale series, e.g. 32,48,64")
@click.option("--resolution", type=int, help="--config: resolution of the base point (default: the config's own)")
@click.option("--radius", type=float, help="R of the scale series and the comparison (default: the config's own)")
@click.option("--radii", help="radii of the R series at fixed scale, e.g. 10,15,20,30")
@click.option("--radii-scale", help="living room: scale of the R series [the smallest of --scales]")
@click.option("--compare", is_flag=True, help="also run the comparison walk / parallel at the base point")
@click.option("--compare-scale", help="living room: scale of the comparison (implies --compare)")
@click.option("--compare-propagation", type=click.Choice(["jacobi", "config"]), default="jacobi", show_default=True,
              help="[propagation] method of both comparison runs; 'config' keeps the config's")
@click.option("--method", type=click.Choice(["walk", "parallel"]), help="[visibility] method of the series (default: the config's)")
@click.option("--workers", type=int, help="LocalCluster workers (radiosity run --workers; default one per core)")
@click.option("--out", "out", type=click.Path(file_okay=False, path_type=Path), default=ROOT / "bench" / "out" / "scale",
              show_default=True, help="results, config copies, job directories")
@click.option("--disk-bytes", default="2GiB", show_default=True, help="size of the disk bandwidth test file")
@click.option("--disk-block-mib", type=click.IntRange(16, 64), default=32, show_default=True, help="its block size")
@click.option("--no-disk", is_flag=True, help="skip the disk measurement (no I/O floor)")
@click.option("--skip-scaling", is_flag=True, help="skip the scale and R series (e.g. only --compare)")
@click.option("--warmup/--no-warmup", default=True, show_default=True,
              help="first run an unreported tiny job per method (resolution 16, R 3) so numba's cache is warm")
@click.option("--interval", type=click.FloatRange(0.02, 10), default=0.1, show_default=True, help="seconds between samples")
@click.option("--keep-stores/--delete-stores", default=True, show_default=True, help="keep each job's store.zarr")
def main(config, living_room, scales, resolutions, resolution, radius, radii, radii_scale, compare, compare_scale,
         compare_propagation, method, workers, out, disk_bytes, disk_block_mib, no_disk, skip_scaling, warmup, interval,
         keep_stores):
    """Per-stage wall, CPU, peak RSS and storage bytes of whole radiosity jobs, against the measured disk bandwidth;
    scaling of visibility with N and R; the walk against the parallel visibility."""
    if bool(config) == bool(living_room):
        raise click.UsageError("give one scene: --config PATH or --living-room")
    out = out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    radius_ov = () if radius is None else ((("visibility", "radius"), radius),)
    method_ov = () if method is None else ((("visibility", "method"), method),)
    tag = lambda r: f"R{r:g}" if r is not None else "Rcfg"

    # scene points: (label for names, text, source TOML, overrides)
    if living_room:
        if resolutions or resolution:
            raise click.UsageError("--resolutions/--resolution apply to --config; the living room's size is --scales")
        scale_list = [Fraction(s) for s in parse_list(scales or "1/8,1/4,1/2,1", str, "--scales")]
        cache = {}

        def point(s: Fraction):
            if s not in cache:
                cache[s] = living_room_config(s, out)
            return f"s{fraction_label(s).replace('/', '_')}", f"scale {fraction_label(s)}", cache[s], ()

        series_points = [point(s) for s in scale_list] if not skip_scaling else []
        radii_point = lambda: point(Fraction(radii_scale) if radii_scale else min(scale_list))
        cmp_point = lambda: point(Fraction(compare_scale) if compare_scale else min(scale_list))
        scene = "living_room"
    else:
        config = config.resolve()
        res_list = parse_list(resolutions, int, "--resolutions")
        if compare_scale or radii_scale or scales:
            raise click.UsageError("--scales/--radii-scale/--compare-scale apply to --living-room; use --resolutions/--resolution")

        def point(res):
            if res is None:
                return "cfg", "config resolution", config, ()
            return f"res{res}", f"resolution {res}", config, ((("voxelization", "resolution"), res),)

        series_points = [point(r) for r in (res_list or [resolution])] if not skip_scaling else []
        radii_point = cmp_point = lambda: point(resolution)
        scene = config.stem
    radii_list = parse_list(radii, float, "--radii") if not skip_scaling else []
    compare = compare or bool(compare_scale)

    specs, series = {}, {"scale": [], "radii": [], "compare": {}}

    def add(pt, r_ov, m_ov, extra=(), suffix=""):
        label, text, source, p_ov = pt
        r = dict(r_ov).get(("visibility", "radius"))
        m = dict(m_ov).get(("visibility", "method"))
        name = f"{scene}-{label}-{tag(r)}" + (f"-{m}" if m else "") + suffix
        specs.setdefault(name, Spec(name, text, source, tuple(p_ov) + tuple(r_ov) + tuple(m_ov) + tuple(extra)))
        return name

    for pt in series_points:
        series["scale"].append(add(pt, radius_ov, method_ov))
    for r in radii_list:
        series["radii"].append(add(radii_point(), ((("visibility", "radius"), r),), method_ov))
    if compare:
        extra = () if compare_propagation == "config" else ((("propagation", "method"), "jacobi"),)
        suffix = "" if compare_propagation == "config" else "-jacobi"
        for m in ("walk", "parallel"):
            series["compare"][m] = add(cmp_point(), radius_ov, ((("visibility", "method"), m),), extra, suffix)

    machine = machine_info(out, job_command())
    disk, disk_error = None, "--no-disk"
    if not no_disk:
        try:
            disk = measure_disk(out, parse_size(disk_bytes), disk_block_mib << 20)
        except OSError as err:
            disk_error = f"failed: {err}"
    head = header_lines(machine, disk, disk_error)
    click.echo("\n".join(head), nl=True)
    doc = {"argv": sys.argv, "machine": machine, "disk": disk, "runs": {}, "series": series, "fits": {}}
    md = ["# bench/scale.py", "```\n" + "\n".join(head) + "\n```"]
    write_outputs(out, doc, None)

    if warmup:
        from pipeline.config import ConfigError, load_config

        warm = {}
        for i, spec in enumerate(specs.values()):
            ov = spec.overrides_dict()
            ov.update({("voxelization", "resolution"): 16, ("visibility", "radius"): 3.0})
            cfg = config_copy(spec.source, out / "configs" / f"_warmup-{i}.toml", ov)
            try:  # one warm-up per visibility method the runs will use
                m = getattr(load_config(cfg).visibility, "method", "default")
            except ConfigError:
                continue  # the run itself reports why
            warm.setdefault(m, cfg)
        for m, cfg in warm.items():
            shutil.rmtree(out / "jobs" / "_warmup", ignore_errors=True)
            t0 = time.perf_counter()
            proc = subprocess.run(job_command() + ["run", str(cfg), "--out", str(out / "jobs" / "_warmup"), "--quiet"]
                                  + (["--workers", str(workers)] if workers else []), capture_output=True, cwd=ROOT)
            click.echo(f"warm-up   {m} visibility: {time.perf_counter() - t0:.1f} s, exit status {proc.returncode} "
                       "(not reported)")
            shutil.rmtree(out / "jobs" / "_warmup", ignore_errors=True)

    failed = 0
    for i, spec in enumerate(specs.values()):
        click.echo(f"\n[{i + 1}/{len(specs)}] {spec.name} ...", nl=False)
        result = run_spec(spec, out, interval, workers, disk, keep_stores)
        doc["runs"][spec.name] = result
        write_outputs(out, doc, None)
        if result.get("error"):
            failed += 1
        if result.get("rc") is None:
            click.echo(f" not run: {result['error']}")
            md += [f"## {spec.name}", f"not run: {result['error']}"]
            continue
        click.echo(f" {result['wall']:.1f} s, exit status {result['rc']}\n")
        click.echo(run_header(result))
        click.echo(stage_table(result))
        notes = run_notes(result)
        click.echo("\n".join("  " + n for n in notes))
        md += [f"## {run_header(result)}", stage_table(result, md=True), "\n".join(f"- {n}" for n in notes)]
        if result.get("error"):
            click.echo(f"  FAILED: {result['error']}")
            md.append(f"FAILED: {result['error']}")

    for key, title, xkey in (("scale", "visibility against N", "N"), ("radii", "visibility against |Sigma_R|", "directions")):
        names = series[key]
        if len(names) < 2:
            continue
        runs = [doc["runs"][n] for n in names]
        what = [r["point"] if key == "scale" else f"R {r['info'].get('radius', '?'):g}" for r in runs]
        text, fits = scaling_section(f"{title} ({', '.join(what)})", runs, xkey)
        text_md, _ = scaling_section(f"## {title}", runs, xkey, md=True)
        doc["fits"][key] = fits
        if text:
            click.echo("\n" + text)
            md.append(text_md)
    if series["compare"]:
        walk, par = (doc["runs"][series["compare"][m]] for m in ("walk", "parallel"))
        text, cmp = compare_section(walk, par)
        text_md, _ = compare_section(walk, par, md=True)
        doc["compare"] = cmp
        click.echo("\n" + text)
        md += ["## walk against parallel", text_md]

    write_outputs(out, doc, md)
    click.echo(f"\nresults: {out / 'results.json'}, {out / 'results.md'}")
    if failed:
        click.echo(f"{failed} run(s) failed or were not run", err=True)
        sys.exit(1)


if __name__ == "__main__":
    main()
