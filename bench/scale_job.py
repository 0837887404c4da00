"""Measuring one job: run it as a subprocess, sample its process tree, split the samples into stages.

How each figure is obtained is told in ``bench.scale``'s docstring.
"""

from __future__ import annotations

import json
import os
import re
import resource
import shutil
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import click
import numpy as np

from bench.scale_config import config_copy
from bench.scale_machine import proc_io
from bench.scale_sampler import IO_KEYS, STATUS_POLL_S, TreeSampler
from pipeline import schema

ROOT = Path(__file__).resolve().parents[1]
# stages in the order job.py runs them; the first three are chained from the
# voxelize start, the last two end at the render start / begin there
FORWARD = ("voxelize", "cluster_start", "visibility")
BACKWARD = ("propagate", "render")
WARMUP_OVERRIDES = {("voxelization", "resolution"): 16, ("visibility", "radius"): 3.0}


def read_json(path: Path):
    """The JSON in ``path``, or None if it is absent or half-written."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def job_command() -> list[str]:
    """``radiosity`` as this interpreter imports it: ``python -m pipeline.cli`` run from the repository root."""
    return [sys.executable, "-m", "pipeline.cli"]


def fresh_job_dir(job: Path):
    if job.exists():
        entries = {p.name for p in job.iterdir()}
        if entries and not entries & {"config.toml", "state", "store.zarr", "timings.json"}:
            raise click.ClickException(f"{job}: exists and is not a job directory; not deleting it")
        shutil.rmtree(job)
    job.parent.mkdir(parents=True, exist_ok=True)


def warm_up(sources, out: Path, workers) -> None:
    """One unreported tiny job per visibility method of ``sources`` [(config, overrides)], so that numba's cache is warm.

    The first run of a kernel in a fresh checkout compiles it (minutes); a
    measured job should not pay that.
    """
    from pipeline.config import ConfigError, load_config

    warm = {}
    for i, (source, overrides) in enumerate(sources):
        cfg = config_copy(source, out / "configs" / f"warmup-{i}.toml", dict(overrides) | WARMUP_OVERRIDES)
        try:
            m = getattr(load_config(cfg).visibility, "method", "default")
        except ConfigError:
            continue  # the run itself reports why
        warm.setdefault(m, cfg)
    job = out / "jobs" / "warmup"
    for m, cfg in warm.items():
        shutil.rmtree(job, ignore_errors=True)
        t0 = time.perf_counter()
        proc = subprocess.run(job_command() + ["run", str(cfg), "--out", str(job), "--quiet"]
                              + (["--workers", str(workers)] if workers else []), capture_output=True, cwd=ROOT)
        click.echo(f"warm-up   {m} visibility: {time.perf_counter() - t0:.1f} s, exit status {proc.returncode} "
                   "(not reported)")
        shutil.rmtree(job, ignore_errors=True)


def _poll(proc, sampler: TreeSampler, status_path: Path, t_start: float, interval: float):
    """Sample until ``proc`` exits (not reaped); (samples, anchors: first status time of each stage)."""
    samples, anchors = [], {}
    stage, next_sample = None, 0.0
    try:
        while os.waitid(os.P_PID, proc.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is None:
            st = read_json(status_path)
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
    return samples, anchors


def _reap(proc):
    """wait4 the exited ``proc``: (exit code, rusage, its I/O bytes: the change of our /proc/self/io)."""
    io_before = proc_io()
    _, wait_status, usage = os.wait4(proc.pid, 0)
    io_after = proc_io()
    names = {"read": "read_bytes", "write": "write_bytes", "rchar": "rchar", "wchar": "wchar"}
    root_io = {k: io_after[names[k]] - io_before[names[k]] for k in IO_KEYS}
    return os.waitstatus_to_exitcode(wait_status), usage, root_io


def run_job(config: Path, job: Path, log: Path, interval: float, workers) -> dict:
    """Run one job as a subprocess and sample its process tree until it exits."""
    fresh_job_dir(job)
    log.parent.mkdir(parents=True, exist_ok=True)
    cmd = job_command() + ["run", str(config), "--out", str(job)] + (["--workers", str(workers)] if workers else [])
    load = os.getloadavg()
    self0 = resource.getrusage(resource.RUSAGE_SELF)
    with open(log, "wb") as logf:
        t_start, p0 = time.time(), time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=ROOT)
    sampler = TreeSampler(proc.pid)
    samples, anchors = _poll(proc, sampler, job / "state" / "status.json", t_start, interval)
    proc.returncode, usage, root_io = _reap(proc)
    t_end, wall = time.time(), time.perf_counter() - p0
    self1 = resource.getrusage(resource.RUSAGE_SELF)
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


def _render_start(anchors: dict, job: Path, how: list):
    if "render" in anchors:
        how.append("render start: status.json")
        return anchors["render"]
    b_meta = job / "store.zarr" / schema.RADIOSITY_B.name / "zarr.json"
    if b_meta.is_file():
        how.append("render start: mtime of radiosity/B/zarr.json")
        return b_meta.stat().st_mtime
    return None


def _timed_intervals(raw: dict, job: Path, seconds: dict):
    """Stage intervals from the voxelize anchor and timings.json (see the module docstring of bench.scale)."""
    t_start, t_end, anchors = raw["t_start"], raw["t_end"], raw["anchors"]
    out, how = [("startup", t_start, anchors["voxelize"])], ["voxelize start: status.json"]
    t = anchors["voxelize"]
    for name in FORWARD:
        if name in seconds:
            out.append((name, t, t + seconds[name]))
            t += seconds[name]
    render0 = _render_start(anchors, job, how)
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


def stage_intervals(raw: dict, job: Path, timings: dict | None):
    """[(stage, t0, t1)] covering [t_start, t_end], and how the boundaries were found."""
    seconds = (timings or {}).get("seconds", {})
    if "voxelize" in raw["anchors"] and seconds:
        return _timed_intervals(raw, job, seconds)
    # no timings (a failed job): the stage status.json showed at each sample
    out, cur, t0 = [], "startup", raw["t_start"]
    for s in raw["samples"]:
        name = s["stage"] or "startup"
        if name != cur:
            out.append((cur, t0, s["t"]))
            cur, t0 = name, s["t"]
    out.append((cur, t0, raw["t_end"]))
    return out, "no timings.json: stages as status.json showed them at each sample"


def _peak_rss(rss_t, rss, a, b):
    """(largest RSS sample in [a, b], estimated?): the two samples around it when none falls inside."""
    inside = (rss_t >= a) & (rss_t <= b)
    if inside.any():
        return float(rss[inside].max()), False
    if len(rss):
        around = [i for i in (np.searchsorted(rss_t, a) - 1, np.searchsorted(rss_t, b)) if 0 <= i < len(rss)]
        return (float(rss[around].max()) if around else None), True
    return None, True


def summarize_stages(raw, intervals, timings, disk):
    """One row per stage (and a total): wall, CPU, bytes, peak RSS, I/O floor."""
    samples = raw["samples"]
    totals = raw["totals"]
    ts = np.array([raw["t_start"]] + [s["t"] for s in samples] + [raw["t_end"]])
    series = {}
    for k in ("cpu",) + IO_KEYS:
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
        row["samples"] = int(((rss_t >= a) & (rss_t <= b)).sum())
        row["peak_rss"], row["peak_rss_estimated"] = _peak_rss(rss_t, rss, a, b)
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


def array_shape(store: Path, name: str):
    meta = read_json(store / name / "zarr.json")
    return meta.get("shape") if meta else None


def du(path: Path):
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


def _visibility_info(store: Path, info: dict) -> None:
    # the walk writes visibility/hits, the parallel lines other arrays: take them all
    info["visibility_arrays"], info["visibility_attrs"] = {}, {}
    for meta_path in sorted((store / "visibility").glob("*/zarr.json"), key=lambda q: q.parent.name != "hits"):
        meta = read_json(meta_path) or {}
        if meta.get("node_type") == "array":
            info["visibility_arrays"][meta_path.parent.name] = meta.get("shape")
            attrs = meta.get("attributes", {})
            if "version" in attrs and not info["visibility_attrs"]:
                info["visibility_attrs"] = {k: v for k, v in attrs.items() if k not in ("doc", "dims", "units")}


def _shard_info(job: Path, info: dict) -> None:
    shard_seconds, trace_seconds = [], []
    for marker in (job / "state" / "visibility").glob("*/shard-*.done"):
        m = read_json(marker)
        if m and "seconds" in m:
            shard_seconds.append(m["seconds"])
            if "trace_seconds" in m:
                trace_seconds.append(m["trace_seconds"])
    info["shard_seconds"] = shard_seconds
    # parallel lines: the part of a task before its chunks are written
    info["shard_trace_seconds"] = trace_seconds if len(trace_seconds) == len(shard_seconds) else []


def _config_and_log_info(job: Path, log: Path, info: dict) -> None:
    try:
        cfg = tomllib.loads((job / "config.toml").read_text())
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


def inspect_job(job: Path, log: Path) -> dict:
    """What the job left behind: timings, sizes, N, |Sigma_R|, sweeps, shards, lines."""
    store = job / "store.zarr"
    info = {"timings": read_json(job / "timings.json"), "status": read_json(job / "state" / "status.json")}
    ijk, offsets = array_shape(store, schema.VOXELS_IJK.name), array_shape(store, schema.DIRECTIONS_OFFSET.name)
    info["N"] = ijk[0] if ijk else (info["timings"] or {}).get("voxels")
    info["directions"] = offsets[0] if offsets else None
    info["hits_shape"] = array_shape(store, schema.VISIBILITY_HITS.name)
    _visibility_info(store, info)
    battrs = (read_json(store / schema.RADIOSITY_B.name / "zarr.json") or {}).get("attributes", {})
    info["iterations"] = battrs.get("iterations")
    info["propagation_method"] = battrs.get("method")
    info["converged"] = battrs.get("converged")
    history = (read_json(job / "state" / "checkpoint.json") or {}).get("history", [])
    info["sweep_seconds"] = [h["seconds"] for h in history if isinstance(h, dict) and "seconds" in h]
    info["store_du"], info["store_apparent"] = du(store) if store.is_dir() else (None, None)
    info["visibility_du"] = du(store / "visibility")[0] if (store / "visibility").is_dir() else None
    _shard_info(job, info)
    _config_and_log_info(job, log, info)
    return info
