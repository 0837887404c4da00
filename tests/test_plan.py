"""Sizing (pipeline.plan): the estimate's counts against the real ones, and run's refusal of a job that cannot fit."""

from __future__ import annotations

import json
from collections import namedtuple
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import pipeline
from pipeline import plan as sizing
from pipeline.config import load_config
from pipeline.errors import UserError
from pipeline.stores import JobDir

ROOT = Path(__file__).resolve().parents[1]
CORNELL = ROOT / "configs" / "cornell_box" / "cornell_box.toml"


def cornell(resolution=32, radius=8.0, method="parallel"):
    config = load_config(CORNELL)
    return config.replace(
        voxelization=config.voxelization.__class__(resolution=resolution),
        visibility=config.visibility.__class__(radius=radius, method=method),
    )


@pytest.mark.parametrize("radius", [12, 20])
def test_sphere_count_formula_matches_the_sphere(radius):
    from workers.sphere import discrete_sphere

    offsets, _ = discrete_sphere(radius)
    exact = sizing.sphere_size(radius)
    assert exact[0] == len(offsets)
    d, front = sizing._sphere_formula(radius)
    assert abs(d / len(offsets) - 1) < 0.01
    assert abs(front / exact[1] - 1) < 0.01


def test_voxel_estimate_within_a_factor_of_the_voxelization(tmp_path):
    from pipeline.stages.voxelize import voxelize_stage

    config = cornell(resolution=16)
    n = voxelize_stage(config, JobDir(tmp_path), verbose=False).n
    est = sizing.estimate(config).voxels
    assert 0.5 < est / n < 2.0


def test_large_radius_is_estimated_without_building_the_sphere(monkeypatch):
    import workers.sphere

    def refuse(*args):
        raise AssertionError("the plan built Sigma_R of a large R")

    monkeypatch.setattr(workers.sphere, "discrete_sphere", refuse)
    est = sizing.estimate(cornell(radius=200))  # Sigma_200 is never built (refused above)
    # the run of R = 200 on this scene: 6.9 GiB peak, 852 MB store, 6,258 voxels
    assert 6.9 / 2 < est.peak_bytes / 2**30 < 6.9 * 2
    assert 852e6 / 2 < est.store_bytes < 852e6 * 2


def test_resolution_4096_is_refused_before_anything_is_written(tmp_path, monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("the job voxelized before the size check refused it")

    monkeypatch.setattr("pipeline.job.voxelize_stage", refuse)
    with pytest.raises(UserError) as err:
        pipeline.run(cornell(resolution=4096, radius=30), tmp_path / "job", verbose=False)
    message = str(err.value)
    assert "\n" not in message and "does not fit" in message and "--force" in message
    assert "GiB" in message or "MB" in message
    assert not (tmp_path / "job").exists()


def test_memory_refusal_names_the_figures(tmp_path, monkeypatch):
    import psutil

    vm = namedtuple("vm", "total available")
    monkeypatch.setattr(psutil, "virtual_memory", lambda: vm(4 * 2**30, 3 * 2**30))
    plan = sizing.estimate(cornell(radius=200))
    with pytest.raises(UserError, match=r"peak memory is about [\d.]+ GiB and this machine has 3.00 GiB available"):
        sizing.check_fits(plan, tmp_path)


def test_disk_refusal_counts_the_existing_store(tmp_path, monkeypatch):
    import shutil

    usage = namedtuple("usage", "total used free")
    plan = sizing.estimate(cornell())
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(10**12, 0, plan.store_bytes // 2))
    with pytest.raises(UserError, match="store needs about"):
        sizing.check_fits(plan, tmp_path / "not" / "yet")
    sizing.check_fits(plan, tmp_path, existing_store_bytes=plan.store_bytes)  # a resume needs only the rest


def test_plan_command_prints_json_and_a_table():
    from pipeline.cli import main

    out = CliRunner().invoke(main, ["plan", str(CORNELL), "--json", "--workers", "3"])
    assert out.exit_code == 0, out.output
    info = json.loads(out.output)
    assert info["workers"] == 3 and info["directions"] == 9194
    assert set(info["seconds"]) >= {"voxelize", "visibility", "propagate", "total"}
    assert np.isclose(info["seconds"]["total"], sum(v for k, v in info["seconds"].items() if k != "total"))
    table = sizing.Plan(**info).table()
    for word in ("voxels", "directions", "store", "peak memory", "time"):
        assert word in table
