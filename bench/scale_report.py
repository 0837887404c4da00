"""The tables and notes ``bench.scale`` prints and writes (plain text or markdown)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from pipeline import schema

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


def num(x, digits=2) -> str:
    if x is None:
        return "-"
    if abs(x) >= 100:
        return f"{x:,.0f}"
    return f"{x:.{digits}f}" if abs(x) >= 1 or x == 0 else f"{x:.{digits + 1}f}"


def ratio(x) -> str:
    return "-" if x is None else (f"{x:.1e}" if x >= 1e4 else num(x, 1))


def mb(x) -> str:
    return "-" if x is None else f"{x / 1e6:,.1f}"


def mib(x, estimated=False) -> str:
    return "-" if x is None else ("~" if estimated else "") + f"{x / 2**20:,.0f}"


def format_table(head, rows, md=False) -> str:
    """Aligned plain-text columns, or a markdown table (first column left, the others right)."""
    if md:
        lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|"]
        return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])
    widths = [max(len(str(x)) for x in col) for col in zip(head, *rows)]

    def fmt(r):
        return "  ".join(str(x).ljust(w) if i == 0 else str(x).rjust(w) for i, (x, w) in enumerate(zip(r, widths)))

    return "\n".join([fmt(head), "  ".join("-" * w for w in widths)] + [fmt(r) for r in rows])


def _sigma_heads(head, md):
    return [h.replace("|Sigma_R|", "\\|Σ_R\\|") for h in head] if md else head


def stage(result, name, key="wall"):
    """``key`` of stage ``name`` of a run, or None."""
    return next((r[key] for r in result.get("stages", []) if r["stage"] == name), None)


def stage_table(result, md=False) -> str:
    info = result["info"]
    head = ["stage", "N", "|Sigma_R|", "wall s", "CPU s", "peak RSS MiB", "written MB", "read MB", "I/O floor s", "wall/floor"]
    rows = []
    for r in result["stages"]:
        floor = r.get("floor")
        rows.append([
            LABELS.get(r["stage"], r["stage"]), f"{info['N']:,}" if info["N"] else "-",
            f"{info['directions']:,}" if info["directions"] else "-", num(r["wall"]), num(r["cpu"]),
            mib(r["peak_rss"], r["peak_rss_estimated"]), mb(r["write"]), mb(r["read"]),
            "-" if floor is None else f"{floor:.3f}", ratio(r.get("wall_over_floor")),
        ])
    return format_table(_sigma_heads(head, md), rows, md)


def _store_note(info):
    return (
        f"store.zarr: {info['store_du'] / 1e6:,.1f} MB on disk (du), {info['store_apparent'] / 1e6:,.1f} MB apparent"
        + (f"; visibility/ {info['visibility_du'] / 1e6:,.1f} MB on disk" if info["visibility_du"] is not None else "")
        + ("; shapes " + ", ".join(f"visibility/{k} {tuple(v)}" for k, v in info["visibility_arrays"].items())
           if info["visibility_arrays"] else "")
    )


def _propagation_note(info, stages):
    sw = info["sweep_seconds"]
    text = f"propagation: {info['iterations']} sweeps ({info['propagation_method']}, radiosity/B attrs)"
    if sw:
        text += f", {np.mean(sw):.3f} s per sweep (state/checkpoint.json; min {min(sw):.3f}, max {max(sw):.3f})"
    if "propagate" in stages and info["iterations"]:
        text += f"; propagate wall / sweeps {stages['propagate']['wall'] / info['iterations']:.3f} s"
    return text


def _visibility_note(info, stages):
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
    return "visibility: " + "; ".join(vis) if vis else None


def _process_note(result):
    tot, last = result["totals"], result["last_sample"]
    return (
        f"process tree: {tot['procs']} process(es) seen, up to {tot['max_procs_sampled']} at once; largest single process "
        f"{tot['max_rss_one_process'] / 2**20:,.0f} MiB (wait4). Exact at exit: CPU {tot['cpu']:.2f} s, written "
        f"{tot['write'] / 1e6:,.1f} MB, read {tot['read'] / 1e6:,.1f} MB; unsampled tail: CPU "
        f"{tot['cpu'] - last['cpu']:.2f} s, written {(tot['write'] - last['write']) / 1e6:,.1f} MB"
        + (f"; outlived the driver (followed up to 5 s): {', '.join(tot['outlived'])}" if tot["outlived"] else "")
    )


def run_notes(result) -> list[str]:
    """What a run's table does not show: store, sweeps, lines, shards, process tree, how stages were placed."""
    info = result["info"]
    stages = {r["stage"]: r for r in result["stages"]}
    notes = []
    if info["store_du"] is not None:
        notes.append(_store_note(info))
    if info["iterations"] is not None:
        notes.append(_propagation_note(info, stages))
    vis = _visibility_note(info, stages)
    if vis:
        notes.append(vis)
    notes.append(_process_note(result))
    sampled = stages.get("total")
    if sampled:
        notes.append(
            f"syscall bytes (rchar/wchar, page cache included): read {sampled['rchar'] / 1e6:,.1f} MB, written "
            f"{sampled['wchar'] / 1e6:,.1f} MB"
        )
    notes.append(
        "rows marked * are time between the job's own stage timers (see bench.scale). "
        f"Stage boundaries: {result['boundaries']}. Load average before the run {result['load_before'][0]:.2f}; "
        f"this script's sampling used {result['monitor_cpu']:.2f} s CPU"
    )
    if result.get("note"):
        notes.append(result["note"])
    return notes


def run_header(result) -> str:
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
    """Least-squares slope of log y on log x, its r^2 and the number of points; None under two distinct x."""
    pts = [(math.log(x), math.log(y)) for x, y in zip(xs, ys) if x and y and x > 0 and y > 0]
    if len({p[0] for p in pts}) < 2:
        return None
    lx, ly = np.array(pts).T
    slope, intercept = np.polyfit(lx, ly, 1)
    resid = ly - (slope * lx + intercept)
    ss = float(((ly - ly.mean()) ** 2).sum())
    return {"slope": float(slope), "r2": 1 - float((resid**2).sum()) / ss if ss > 0 else 1.0, "points": len(pts)}


def scaling_section(title, results, xkey, md=False):
    """Visibility (and the others) against N or |Sigma_R|; returns (text, fits)."""
    ok = [r for r in results if r.get("rc") == 0]
    if not ok:
        return "", {}
    head = ["run", "N", "|Sigma_R|", "lines", "visibility s", "visibility CPU s", "propagate s", "total s", "store MB"]
    rows = [[r["name"], f"{r['info']['N']:,}", f"{r['info']['directions']:,}",
             f"{r['info']['lines']:,}" if r["info"].get("lines") else "-", num(stage(r, "visibility")),
             num(stage(r, "visibility", "cpu")), num(stage(r, "propagate")), num(r["wall"]),
             mb(r["info"]["store_du"])] for r in ok]
    xs = [r["info"]["N" if xkey == "N" else "directions"] for r in ok]
    fits = {
        "visibility_wall": loglog_fit(xs, [stage(r, "visibility") for r in ok]),
        "visibility_cpu": loglog_fit(xs, [stage(r, "visibility", "cpu") for r in ok]),
        "propagate_wall": loglog_fit(xs, [stage(r, "propagate") for r in ok]),
        "store_du": loglog_fit(xs, [r["info"]["store_du"] for r in ok]),
    }
    xname = "N" if xkey == "N" else "|Sigma_R|"
    lines = [f"{title}", "", format_table(_sigma_heads(head, md), rows, md), ""]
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
    """The walk against the parallel lines at one point; returns (text, figures)."""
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
        p = next((x for x in par["stages"] if x["stage"] == r["stage"]), None)
        if p is None:
            continue
        rows.append([LABELS.get(r["stage"], r["stage"]), num(r["wall"]), num(p["wall"]),
                     num(r["wall"] / p["wall"]) if p["wall"] > 0 else "-", num(r["cpu"]), num(p["cpu"]),
                     mb(r["write"]), mb(p["write"])])
    lines.append(format_table(head, rows, md))
    vw, vp = stage(walk, "visibility"), stage(par, "visibility")
    walk_over_par = vw / vp if vw and vp else None
    lines.append("")
    lines.append(f"visibility: walk {vw:.2f} s, parallel {vp:.2f} s: walk/parallel = {walk_over_par:.2f}"
                 if walk_over_par else "visibility: -")
    versions = (walk["info"]["visibility_attrs"].get("version"), par["info"]["visibility_attrs"].get("version"))
    if versions[0] is not None and versions[0] == versions[1]:
        lines.append(f"warning: both stores carry visibility version {versions[0]!r}: is the parallel method wired into the stages?")
    diff = b_difference(Path(walk["job_dir"]), Path(par["job_dir"]))
    if diff:
        lines.append(f"B: max |B_parallel - B_walk| / max B_walk = {diff['max_rel']:.2e}, "
                     f"median per-voxel relative difference {diff['median_rel']:.2e} (N = {diff['n']:,})")
    return "\n".join(lines), {"visibility_walk_over_parallel": walk_over_par, "B_difference": diff}


def b_difference(job_a: Path, job_b: Path):
    """Largest and median per-voxel relative difference of two jobs' B, or None."""
    try:
        import zarr

        a = np.asarray(zarr.open_array(str(job_a / "store.zarr"), path=schema.RADIOSITY_B.name, mode="r")[...], np.float64)
        b = np.asarray(zarr.open_array(str(job_b / "store.zarr"), path=schema.RADIOSITY_B.name, mode="r")[...], np.float64)
    except Exception:
        return None
    if a.shape != b.shape or not a.size:
        return None
    top = float(np.abs(a).max()) or 1.0
    per = np.abs(b - a).max(axis=1) / np.maximum(np.abs(a).max(axis=1), 1e-30 * top)
    return {"max_rel": float(np.abs(b - a).max() / top), "median_rel": float(np.median(per)), "n": int(a.shape[0])}


def write_outputs(out: Path, doc: dict, sections_md: list[str] | None):
    """``results.json`` always; ``results.md`` once the markdown sections are complete."""
    (out / "results.json").write_text(json.dumps(doc, indent=1, default=str) + "\n")
    if sections_md is not None:
        (out / "results.md").write_text("\n\n".join(sections_md) + "\n")
