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
          "sweep_s": 19.47, "wall": 463.8, "from": "docs/benchmarks.md (headline run)"}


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
    if not est or not meas:
        return "-"
    return f"{est / meas:.2f}"


def table(measured: dict) -> str:
    from pipeline.config import load_config
    from pipeline.plan import estimate

    head = ("| case | N meas. | N est. | store meas. | store est. | peak meas. | peak est. | vis. s meas. | vis. s est. "
            "| sweeps meas. / est. | prop. s meas. | prop. s est. |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    rows, worst = [head], 1.0
    for name, m in measured.items():
        if m.get("rc") not in (0, None):
            rows.append(f"| {name} | failed (rc {m['rc']}) |" + " |" * 10)
            continue
        e = estimate(load_config(m["source"]))
        pairs = [(e.voxels, m["voxels"]), (e.store_bytes, m["store_bytes"]), (e.peak_bytes, m["peak_rss"]),
                 (e.seconds["visibility"], m["visibility_s"]), (e.seconds["propagate"], m["propagate_s"])]
        for est, meas in pairs:
            if est and meas:
                worst = max(worst, est / meas, meas / est)
        rows.append(
            f"| {name} | {m['voxels']:,} | {e.voxels:,} ({_ratio(e.voxels, m['voxels'])}) | "
            f"{m['store_bytes'] / 1e6:,.1f} MB | {e.store_bytes / 1e6:,.1f} MB ({_ratio(e.store_bytes, m['store_bytes'])}) | "
            f"{m['peak_rss'] / 2**30:.2f} GiB | {e.peak_bytes / 2**30:.2f} GiB ({_ratio(e.peak_bytes, m['peak_rss'])}) | "
            f"{m['visibility_s']:.1f} | {e.seconds['visibility']:.1f} ({_ratio(e.seconds['visibility'], m['visibility_s'])}) | "
            f"{m['sweeps']} / {e.sweeps} | {m['propagate_s']:.1f} | "
            f"{e.seconds['propagate']:.1f} ({_ratio(e.seconds['propagate'], m['propagate_s'])}) |"
        )
    rows.append("")
    rows.append(f"Worst ratio either way over these figures: {worst:.2f}x. In brackets: estimate / measured. "
                "Peak: the largest RSS summed over the job's process tree (driver and dask workers). "
                "Rows measured by `--run` ran under `nice -n 10` on a shared machine; the living room at scale 1 "
                "is the headline run of docs/benchmarks.md.")
    return "\n".join(rows)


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
    measured["living room 1 (headline)"] = dict(SCALE1)
    body = table(measured)
    click.echo(body)
    if not no_docs:
        write_docs("plan_check", body, command_line(), page=PAGE, title="Estimate against measured")


if __name__ == "__main__":
    main()
