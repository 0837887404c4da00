"""``radiosity plan`` against measured jobs: the estimate of each figure next to what a real run gave.

    python -m bench.plan_check --run          # run every case (minutes), then write the table
    python -m bench.plan_check                # the table again from the stored measurements

Each case is a ``radiosity run`` subprocess in a fresh job directory
(``bench.scale_job.run_job``: the process tree sampled every 0.1 s for RSS),
the test scenes (the Cornell box parts at resolution 32, both methods, R 8 to
60), the two Cornell configs and the living room at scales 1/8 and 1/4.  The
living room at scale 1 is not rerun here (eight minutes): its row takes the
figures of the headline run in docs/benchmarks.md (:data:`SCALE1`).

The measurements go to ``bench/out/plan_check/measured.json``; the table, the
estimate over the measured value of voxels, store bytes, peak memory,
visibility and propagation time, goes to docs/sizing.md (block
``plan_check``) through ``bench.report.write_docs``.  The per-entry constants
of ``pipeline.plan`` were fitted on these same runs, so the table shows how
well one set of constants spans the cases, not a held-out test.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import click

from bench.report import command_line, write_docs
from bench.scale_config import config_copy
from bench.scale_job import inspect_job, run_job

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "out" / "plan_check"
PAGE = ROOT / "docs" / "sizing.md"
CORNELL = ROOT / "configs" / "cornell_box" / "cornell_box.toml"
CORNELL_WALK = ROOT / "configs" / "cornell_box" / "cornell_box_walk.toml"
LIVING = ROOT / "configs" / "living_room"


def _small(method, radius):
    prop = "gauss-seidel" if method == "walk" else "jacobi"
    return {("voxelization", "resolution"): 32, ("visibility", "radius"): float(radius),
            ("visibility", "method"): method, ("propagation", "method"): prop}


# name -> (source config, overrides)
CASES = {
    "cornell r32 walk R8": (CORNELL, _small("walk", 8)),
    "cornell r32 walk R16": (CORNELL, _small("walk", 16)),
    "cornell r32 parallel R16": (CORNELL, _small("parallel", 16)),
    "cornell r32 parallel R60": (CORNELL, _small("parallel", 60)),
    "cornell walk config": (CORNELL_WALK, {}),
    "cornell default": (CORNELL, {}),
    "living room 1/8": (LIVING / "living_room_s1-8.toml", {}),
    "living room 1/4": (LIVING / "living_room_s1-4.toml", {}),
}

# The headline run of the living room at scale 1 (docs/benchmarks.md, Headline figures)
SCALE1 = {"source": str(LIVING / "living_room.toml"), "voxels": 984721, "store_bytes": 6401762113,
          "peak_rss": int(1.87 * 2**30), "visibility_s": 239.2, "propagate_s": 215.4, "sweeps": 11,
          "sweep_s": 19.47, "wall": 463.8, "load_before": 2.11, "from": "docs/benchmarks.md (headline run)"}


def measure(name, source, overrides, workers):
    slug = name.replace(" ", "_").replace("/", "-")
    config = config_copy(Path(source), OUT / "configs" / f"{slug}.toml", overrides)
    job = OUT / "jobs" / slug
    raw = run_job(config, job, OUT / "logs" / f"{slug}.log", 0.1, workers)
    info = inspect_job(job, OUT / "logs" / f"{slug}.log")
    t = (info.get("timings") or {}).get("seconds", {})
    sweeps = info.get("sweep_seconds") or []
    by_stage, cpu_by_stage, cpu_before = {}, {}, 0.0
    for s in raw["samples"]:
        by_stage[s["stage"]] = max(by_stage.get(s["stage"], 0), s["rss"])
        # CPU seconds of the tree while a stage ran: less moved by other load on the machine than wall time
        cpu_by_stage[s["stage"]] = cpu_by_stage.get(s["stage"], 0.0) + s["cpu"] - cpu_before
        cpu_before = s["cpu"]
    row = {
        "source": str(config), "rc": raw["rc"], "wall": raw["wall"], "voxels": info.get("N"),
        "directions": info.get("directions"), "store_bytes": (info.get("timings") or {}).get("store_bytes"),
        "peak_rss": max((s["rss"] for s in raw["samples"]), default=0), "peak_rss_by_stage": by_stage, "cpu_by_stage": cpu_by_stage,
        "voxelize_s": t.get("voxelize"), "visibility_s": t.get("visibility"), "propagate_s": t.get("propagate"),
        "sweeps": len(sweeps), "sweep_s": (sum(sweeps) / len(sweeps)) if sweeps else None,
        "load_before": raw["load_before"][0], "from": "bench.plan_check --run",
    }
    shutil.rmtree(job, ignore_errors=True)  # the stores take gigabytes; the figures are kept
    return row


def _ratio(est, meas):
    return f" ({est / meas:.2f})" if est and meas else ""


def _cells(name, m, e):
    """Table cells of one case: measured and estimated figures, the ratio in brackets."""
    def pair(meas, est, fmt):
        return [fmt(meas) if meas is not None else "-", (fmt(est) + _ratio(est, meas)) if est is not None else "-"]

    mb, gib, sec = (lambda v: f"{v / 1e6:,.1f} MB"), (lambda v: f"{v / 2**30:.2f} GiB"), (lambda v: f"{v:,.1f}")
    cells = [name, f"{m['load_before']:.1f}" if m.get("load_before") is not None else "-"]
    cells += pair(m.get("voxels"), e.voxels, lambda v: f"{v:,}")
    cells += pair(m.get("store_bytes"), e.store_bytes, mb)
    cells += pair(m.get("peak_rss"), e.peak_bytes, gib)
    cells += pair(m.get("visibility_s"), e.seconds["visibility"], sec)
    cells.append(f"{m.get('sweeps', '-')} / {e.sweeps}")
    cells += pair(m.get("propagate_s"), e.seconds["propagate"], sec)
    cells += pair(m.get("wall"), e.seconds["total"], sec)
    return cells


def table(measured: dict) -> str:
    from pipeline.config import load_config
    from pipeline.plan import estimate

    head = ["case", "load", "N", "N est.", "store", "store est.", "peak", "peak est.", "visibility s", "est.",
            "sweeps / est.", "propagate s", "est.", "job s", "est."]
    rows = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
    for name, m in measured.items():
        if m.get("rc") not in (0, None):
            rows.append(f"| {name} | failed (rc {m['rc']}) |" + " |" * (len(head) - 2))
            continue
        config = load_config(m["source"])
        if m.get("overrides"):
            config = config.replace(**m["overrides"](config))
        rows.append("| " + " | ".join(_cells(name, m, estimate(config))) + " |")
    rows.append("")
    rows.append("Measured, then estimated; in brackets estimate / measured. Load: the load average when the job "
                "started (2 cores). Peak: the largest RSS summed over the job's process tree (driver and dask "
                "workers, sampled every 0.1 s). Job s: the whole `radiosity run` command (the estimate: its stages).")
    return "\n".join(rows)


def _issue_r200(config):
    from dataclasses import replace

    return {"voxelization": replace(config.voxelization, resolution=32),
            "visibility": replace(config.visibility, radius=200.0, method="parallel")}


# Figures of other runs: the headline run of the living room at scale 1 (docs/benchmarks.md), and the run of
# issue 23 (R = 200 on the Cornell box at resolution 32: 7 minutes, 6.9 GiB, 852 MB)
OTHER_RUNS = {
    "living room 1 (headline run)": SCALE1,
    "cornell r32 parallel R200 (issue 23)": {
        "source": str(CORNELL), "overrides": _issue_r200, "voxels": 6258, "store_bytes": 852e6,
        "peak_rss": 6.9 * 2**30, "wall": 420.0, "from": "issue 23"},
}


@click.command()
@click.option("--run", "do_run", is_flag=True, help="run the cases (minutes); else reuse the stored measurements")
@click.option("--cases", default="", help="comma-separated case names to run (default all)")
@click.option("--workers", type=int, default=None, help="LocalCluster workers of each job (default the config's)")
@click.option("--no-docs", is_flag=True, help="print the table, do not write docs/sizing.md")
def main(do_run, cases, workers, no_docs):
    store = OUT / "measured.json"
    measured = json.loads(store.read_text()) if store.is_file() else {}
    if do_run:
        names = [c.strip() for c in cases.split(",") if c.strip()] or list(CASES)
        for name in names:
            source, overrides = CASES[name]
            click.echo(f"running {name} ...", err=True)
            measured[name] = measure(name, source, overrides, workers)
            store.parent.mkdir(parents=True, exist_ok=True)
            store.write_text(json.dumps(measured, indent=1))
            click.echo(json.dumps(measured[name]), err=True)
    measured = {k: measured[k] for k in list(CASES) if k in measured}
    measured.update(OTHER_RUNS)
    body = table(measured)
    click.echo(body)
    if not no_docs:
        write_docs("plan_check", body, command_line(), page=PAGE, title="Estimate against measured")


if __name__ == "__main__":
    main()
