"""What ``bench.scale`` runs: its options, the scene points and the jobs (``Spec``) of each series."""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Callable

import click

from bench.scale_config import check_config, config_copy, fraction_label, living_room_config
from bench.scale_job import inspect_job, run_job, stage_intervals, summarize_stages

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class ScaleOptions:
    """The command line of ``bench.scale`` (see its ``--help``), frozen."""

    config: Path | None = None
    living_room: bool = False
    scales: str | None = None
    resolutions: str | None = None
    resolution: int | None = None
    radius: float | None = None
    radii: str | None = None
    radii_scale: str | None = None
    compare: bool = False
    compare_scale: str | None = None
    compare_propagation: str = "jacobi"
    method: str | None = None
    workers: int | None = None
    out: Path = ROOT / "bench" / "out" / "scale"
    disk_bytes: str = "2GiB"
    disk_block_mib: int = 32
    no_disk: bool = False
    skip_scaling: bool = False
    warmup: bool = True
    interval: float = 0.1
    keep_stores: bool = True
    write_docs: bool = False


@dataclass(frozen=True)
class ScenePoint:
    """A scene at one size: a label for names, its text, the source TOML and its size overrides."""

    label: str
    text: str
    source: Path
    overrides: tuple = ()


@dataclass(frozen=True)
class Spec:
    """One job: a scene point, R and methods."""

    name: str
    point: str  # "scale 1/8" / "resolution 48" / "config resolution"
    source: Path
    overrides: tuple  # ((table, key), value) pairs

    def overrides_dict(self):
        return dict(self.overrides)


@dataclass
class Plan:
    """The jobs to run, by name, and which of them form each series."""

    scene: str
    specs: dict = field(default_factory=dict)
    series: dict = field(default_factory=lambda: {"scale": [], "radii": [], "compare": {}})


def parse_list(text, kind, what):
    if text is None:
        return []
    try:
        return [kind(x) for x in text.replace(" ", "").split(",") if x]
    except (ValueError, ZeroDivisionError):
        raise click.BadParameter(f"{what}: not a comma-separated list: {text!r}") from None


def _living_room_points(opts: ScaleOptions, out: Path):
    if opts.resolutions or opts.resolution:
        raise click.UsageError("--resolutions/--resolution apply to --config; the living room's size is --scales")
    scale_list = [Fraction(s) for s in parse_list(opts.scales or "1/8,1/4,1/2,1", str, "--scales")]
    cache = {}

    def point(s: Fraction) -> ScenePoint:
        if s not in cache:
            cache[s] = living_room_config(s, out)
        return ScenePoint(f"s{fraction_label(s).replace('/', '_')}", f"scale {fraction_label(s)}", cache[s])

    series = [point(s) for s in scale_list] if not opts.skip_scaling else []
    radii_point = lambda: point(Fraction(opts.radii_scale) if opts.radii_scale else min(scale_list))  # noqa: E731
    cmp_point = lambda: point(Fraction(opts.compare_scale) if opts.compare_scale else min(scale_list))  # noqa: E731
    return "living_room", series, radii_point, cmp_point


def _config_points(opts: ScaleOptions):
    config = opts.config.resolve()
    if opts.compare_scale or opts.radii_scale or opts.scales:
        raise click.UsageError("--scales/--radii-scale/--compare-scale apply to --living-room; use --resolutions/--resolution")

    def point(res) -> ScenePoint:
        if res is None:
            return ScenePoint("cfg", "config resolution", config)
        return ScenePoint(f"res{res}", f"resolution {res}", config, ((("voxelization", "resolution"), res),))

    res_list = parse_list(opts.resolutions, int, "--resolutions")
    series = [point(r) for r in (res_list or [opts.resolution])] if not opts.skip_scaling else []
    same = lambda: point(opts.resolution)  # noqa: E731
    return config.stem, series, same, same


def _add(plan: Plan, pt: ScenePoint, r_ov, m_ov, extra=(), suffix="") -> str:
    r = dict(r_ov).get(("visibility", "radius"))
    m = dict(m_ov).get(("visibility", "method"))
    tag = f"R{r:g}" if r is not None else "Rcfg"
    name = f"{plan.scene}-{pt.label}-{tag}" + (f"-{m}" if m else "") + suffix
    overrides = tuple(pt.overrides) + tuple(r_ov) + tuple(m_ov) + tuple(extra)
    plan.specs.setdefault(name, Spec(name, pt.text, pt.source, overrides))
    return name


def make_plan(opts: ScaleOptions, out: Path) -> Plan:
    """The jobs of the scale series, the R series and the comparison that ``opts`` asks for."""
    if bool(opts.config) == bool(opts.living_room):
        raise click.UsageError("give one scene: --config PATH or --living-room")
    points: tuple[str, list, Callable, Callable] = (
        _living_room_points(opts, out) if opts.living_room else _config_points(opts))
    scene, series_points, radii_point, cmp_point = points
    plan = Plan(scene)
    radius_ov = () if opts.radius is None else ((("visibility", "radius"), opts.radius),)
    method_ov = () if opts.method is None else ((("visibility", "method"), opts.method),)
    for pt in series_points:
        plan.series["scale"].append(_add(plan, pt, radius_ov, method_ov))
    for r in parse_list(opts.radii, float, "--radii") if not opts.skip_scaling else []:
        plan.series["radii"].append(_add(plan, radii_point(), ((("visibility", "radius"), r),), method_ov))
    if opts.compare or opts.compare_scale:
        keep = opts.compare_propagation == "config"
        extra = () if keep else ((("propagation", "method"), "jacobi"),)
        for m in ("walk", "parallel"):
            plan.series["compare"][m] = _add(plan, cmp_point(), radius_ov, ((("visibility", "method"), m),), extra,
                                             "" if keep else "-jacobi")
    return plan


def _checked_config(spec: Spec, cfg: Path, result: dict):
    """The loader's error for the copy of ``spec`` at ``cfg`` (None: it loads); falls back to the walk if the key is unknown."""
    error = check_config(cfg)
    if error and "[visibility] method: unknown key" in error and spec.overrides_dict().get(("visibility", "method")) == "walk":
        # a loader without the key has only the walk
        ov = {k: v for k, v in spec.overrides_dict().items() if k != ("visibility", "method")}
        config_copy(spec.source, cfg, ov)
        result["note"] = "[visibility] method unknown to this checkout's loader: ran its default (the walk)"
        error = check_config(cfg)
    return error


def run_spec(spec: Spec, out: Path, interval, workers, disk, keep_store) -> dict:
    """Run one job of the plan and measure it: what ``bench.scale_report`` prints."""
    cfg = config_copy(spec.source, out / "configs" / f"{spec.name}.toml", spec.overrides_dict())
    result = {"name": spec.name, "point": spec.point, "source": str(spec.source), "config": str(cfg),
              "overrides": {f"[{t}] {k}": v for (t, k), v in spec.overrides}, "note": None}
    error = _checked_config(spec, cfg, result)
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
