"""``JOBDIR/report.html``: one self-contained page of what a run produced.

The images (embedded), the false-colour illuminance maps with their scale,
the sensor sets, the per-surface table, the energy balance, the propagation's
convergence (an inline SVG) and the stage times, read from the files the run
wrote.  No network, no scripts: it opens from a file or an e-mail.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import json
import math
from pathlib import Path
from urllib.parse import quote

from pipeline.images import FALSE_COLOUR_STOPS
from pipeline.stores import JobDir, atomic_write_bytes

REPORT_HTML = "report.html"
_STYLE = """body{font-family:system-ui,sans-serif;margin:2em;max-width:72em;color:#222}
table{border-collapse:collapse;margin:0.5em 0 1.5em}td,th{border:1px solid #ccc;padding:2px 6px;text-align:right}
th{background:#f3f3f3}td:first-child,th:first-child{text-align:left}figure{display:inline-block;margin:0 1em 1em 0}
figcaption{font-size:90%}.bar{height:14px;width:256px}.ticks{display:flex;justify-content:space-between;width:256px;
font-size:80%}"""


def _esc(x) -> str:
    return html.escape(str(x))


def _image(path: Path, caption: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode()
    return (f'<figure><img src="data:image/png;base64,{data}" alt="{_esc(caption)}">'
            f"<figcaption>{_esc(caption)}</figcaption></figure>")


def _legend(top: float, unit: str) -> str:
    stops = ", ".join(f"rgb({int(r)},{int(g)},{int(b)})" for r, g, b in FALSE_COLOUR_STOPS)
    ticks = "".join(f"<span>{top * f:g}</span>" for f in (0.0, 0.25, 0.5, 0.75, 1.0))
    return (f'<div class="bar" style="background:linear-gradient(to right, {stops})"></div>'
            f'<div class="ticks">{ticks}</div><div style="font-size:80%">{_esc(unit)} (above {top:g}: the top '
            "colour; black: nothing seen)</div>")


def _table(rows: list[list], header: list[str], raw_first=False) -> str:
    # raw_first: the first cell of each row is HTML already (a link)
    head = "".join(f"<th>{_esc(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c if raw_first and k == 0 else _esc(c)}</td>" for k, c in enumerate(row))
                   + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _csv_rows(path: Path):
    return list(csv.DictReader(io.StringIO(path.read_text()))) if path.is_file() else []


def _convergence_svg(history: list, width=480, height=200) -> str:
    """An SVG of log10 of the residual and of the error bound against the sweep."""
    points = [(h["iteration"], h.get("change"), h.get("bound")) for h in history]
    values = [v for _, c, b in points for v in (c, b) if v and v > 0]
    if not values:
        return (f"<p>{len(points)} sweep(s), the last with a residual of 0: nothing reflects light back.</p>"
                if points else "<p>No sweeps: nothing to propagate.</p>")
    lo, hi = math.floor(math.log10(min(values))), math.ceil(math.log10(max(values)))
    hi = hi if hi > lo else lo + 1
    n = max(p[0] for p in points)
    pad = 40

    def xy(i, v):
        x = pad + (width - 2 * pad) * (i / n if n else 0.0)
        y = height - pad + (height - 2 * pad) * -((math.log10(v) - lo) / (hi - lo))
        return f"{x:.1f},{y:.1f}"

    lines = []
    for k, colour, label in ((1, "#1f77b4", "residual"), (2, "#d62728", "error bound")):
        pts = " ".join(xy(p[0], p[k]) for p in points if p[k] and p[k] > 0)
        lines.append(f'<polyline fill="none" stroke="{colour}" stroke-width="1.5" points="{pts}"/>')
        lines.append(f'<text x="{width - pad - 90}" y="{12 + 14 * k}" fill="{colour}" font-size="12">{label}</text>')
    axis = [f'<line x1="{pad}" y1="{height - pad}" x2="{width - pad}" y2="{height - pad}" stroke="#888"/>',
            f'<line x1="{pad}" y1="{pad}" x2="{pad}" y2="{height - pad}" stroke="#888"/>',
            f'<text x="{width / 2 - 20}" y="{height - 8}" font-size="12">sweep (1 .. {n})</text>']
    for e in range(lo, hi + 1):
        y = height - pad - (height - 2 * pad) * (e - lo) / (hi - lo)
        axis.append(f'<text x="4" y="{y + 4:.1f}" font-size="11">1e{e}</text>')
    return f'<svg width="{width}" height="{height}" xmlns="http://www.w3.org/2000/svg">{"".join(axis + lines)}</svg>'


def write_report(job: JobDir, config, timings: dict, extra: dict | None = None) -> Path:
    """Write ``report.html`` from the job directory's files; returns its path.

    ``timings``: seconds per stage; ``extra``: more figures for the summary table (name -> value).
    """
    root = job.root
    parts = [f"<h1>Radiosity job {_esc(root.name)}</h1>", f"<p>Config: {_esc(config.source)}</p>"]
    summary = [[k, v] for k, v in (extra or {}).items()]
    summary += [[f"{k} s", f"{v:.1f}"] for k, v in timings.items()]
    parts += ["<h2>Summary</h2>", _table(summary, ["", ""])]

    scales = {}
    fc = job.images / "false_colour.json"
    if fc.is_file():
        scales = json.loads(fc.read_text())
    if config.cameras:
        parts.append("<h2>Images</h2>")
        for cam in config.cameras:
            png = job.images / f"{cam.name}.png"
            if png.is_file():
                parts.append(_image(png, f"{cam.name}: radiance B/π, tone-mapped"))
            s = scales.get(cam.name)
            if s and (job.images / s["png"]).is_file():
                parts.append(_image(job.images / s["png"], f"{cam.name}: illuminance of the surfaces seen")
                             + _legend(float(s["top"]), s["unit"]))

    sensors = _csv_rows(root / "sensors.csv")
    if sensors:
        parts += ["<h2>Sensors</h2>", _table(
            [[r["name"], r["points"], r["lux_mean"], r["lux_min"], r["lux_max"], r["uniformity"]] for r in sensors],
            ["set", "points", "mean lux", "min lux", "max lux", "uniformity (min/mean)"])]

    scenarios = _csv_rows(root / "scenarios.csv")
    if scenarios:
        def named(r):
            name = r["scenario"]
            page = root / "scenarios" / name / REPORT_HTML
            if not page.is_file():
                return _esc(name)
            return f"<a href='scenarios/{quote(name)}/{REPORT_HTML}'>{_esc(name)}</a>"

        parts += ["<h2>Scenarios</h2>", _table(
            [[named(r), r["sensors"], r["lux_mean"], r["lux_min"], r["uniformity"], r["emitted_g"], r["absorbed_g"]]
             for r in scenarios],
            ["scenario", "sensors", "mean lux", "min lux", "uniformity", "emitted W (G)", "absorbed W (G)"],
            raw_first=True)]

    surfaces = _csv_rows(root / "surfaces.csv")
    if surfaces:
        parts += ["<h2>Surfaces</h2>", _table(
            [[r["object"], r["material"], r["side"], r["area"], r["mesh_area"], r["lux_mean"], r["lux_min"],
              r["lux_max"], r["uniformity"], r["absorbed_g"], r["reflected_g"]] for r in surfaces],
            ["object", "material", "side", "area", "mesh area", "mean lux", "min lux", "max lux", "uniformity",
             "absorbed W (G)", "reflected W (G)"])]

    energy = root / "energy.json"
    if energy.is_file():
        e = json.loads(energy.read_text())
        rows = [[k, *(f"{v:.6g}" for v in e[k])] for k in ("emitted", "from_sky", "absorbed", "escaped", "imbalance")]
        parts += ["<h2>Energy balance</h2>", f"<p>{_esc(e.get('units', ''))}</p>", _table(rows, ["", "R", "G", "B"])]

    checkpoint = job.state / "checkpoint.json"
    if checkpoint.is_file():
        history = json.loads(checkpoint.read_text()).get("history", [])
        parts += ["<h2>Convergence</h2>", _convergence_svg(history)]

    page = (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{_esc(root.name)}</title>"
            f"<style>{_STYLE}</style></head><body>{''.join(parts)}</body></html>")
    path = root / REPORT_HTML
    atomic_write_bytes(path, page.encode())
    return path
