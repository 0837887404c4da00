"""Lighting scenarios (issue 24, item 7): ``[[scenarios]]`` solved on one visibility store, each in its own folder.

A scenario must give what a job of the same materials gives (the same
voxels, the same store, the same sweeps: bit for bit), keep the job's and
the other scenarios' results as they are, and obey what the physics says of
lights that share a scene: with the reflectances fixed, B is linear in the
emitters' exitance and the sky, so two scenarios add up to a third.
"""

import csv
import subprocess
import sys

import numpy as np
import pytest

import pipeline
from pipeline.config import ConfigError, dump_config, load_config, parse_config
from pipeline.scenarios import JOB_ROW, check_scenarios, scenario_materials
from reference import lighting

slow = pytest.mark.slow


def _raw(tmp_path, scenarios):
    config, _ = lighting.light_over_floor(tmp_path)
    raw = {"objects": [{"mesh": str(o.mesh), "material": o.material} for o in config.objects],
           "materials": {"light": {"reflectance": [0.0] * 3, "exitance": [2.0] * 3},
                         "floor": {"reflectance": [0.5] * 3}, "ghost": {"reflectance": [0.1] * 3}},
           "scenarios": scenarios}
    return raw


def test_scenarios_read_and_write_back(tmp_path):
    raw = _raw(tmp_path, [
        {"name": "Evening", "materials": {"light": {"exitance": [0.5, 0.4, 0.3]}},
         "scene": {"sky": "cie-overcast", "horizontal": [100.0] * 3, "ground": 0.3}},
        {"name": "red floor", "materials": {"floor": {"reflectance": [0.7, 0.1, 0.1]}}},
    ])
    with pytest.warns(UserWarning, match="ghost"):
        config = parse_config(raw, tmp_path / "job.toml")
    evening, red = config.scenarios
    assert evening.materials[0].exitance == (0.5, 0.4, 0.3) and evening.materials[0].reflectance is None
    assert evening.scene.sky == "cie-overcast" and evening.scene.ground == 0.3
    assert red.scene is None and red.materials[0].reflectance == (0.7, 0.1, 0.1)
    (tmp_path / "again.toml").write_text(dump_config(config))
    with pytest.warns(UserWarning, match="ghost"):
        assert load_config(tmp_path / "again.toml").scenarios == config.scenarios
    # the scene's materials in a scenario: only the changed ones move
    rho, e = scenario_materials(("light", "floor"), [[0.0] * 3, [0.5] * 3], [[2.0] * 3, [0.0] * 3], evening)
    assert rho.tolist() == [[0.0] * 3, [0.5] * 3] and e.tolist() == [[0.5, 0.4, 0.3], [0.0] * 3]


@pytest.mark.parametrize("scenarios, message", [
    ([{"materials": {}}], r"\[\[scenarios\]\] #1 name: missing"),
    ([{"name": "../x"}], r"\[\[scenarios\]\] #1 name: "),
    ([{"name": "a"}, {"name": "A"}], r"\[\[scenarios\]\] #2 name: duplicate scenario name 'A'"),
    ([{"name": "a", "lights": 1}], r"\[\[scenarios\]\] #1 lights: unknown key \(known: materials, name, scene\)"),
    ([{"name": "a", "materials": {"floor": {}}}], r"\[scenarios.materials.floor\] reflectance: give reflectance or"),
    ([{"name": "a", "materials": {"floor": {"exitance": [1, 1, 1]}}}],
     r"\[scenarios.materials.floor\] exitance: \[materials.floor\] emits nothing in the job"),
    ([{"name": "a", "materials": {"floor": {"reflectance": [1.0, 0, 0]}}}], r"reflectance: every component must be < 1"),
    ([{"name": "a", "scene": {"sky": "cie-overcast"}}], r"\[scenarios.scene\] zenith: an overcast sky needs"),
    ([{"name": "a", "scene": {"brightness": 1}}], r"\[scenarios.scene\] brightness: unknown key"),
    ({"name": "a"}, r"scenarios: must be an array of tables"),
])
def test_scenario_errors_name_the_table_and_key(tmp_path, scenarios, message):
    with pytest.warns(UserWarning):
        with pytest.raises(ConfigError, match=message) as err:
            parse_config(_raw(tmp_path, scenarios), tmp_path / "job.toml")
    assert "\n" not in str(err.value) and str(tmp_path / "job.toml") in str(err.value)


def test_scenarios_are_checked_against_the_scenes_materials(tmp_path):
    # a mesh's own materials are known only once the scene is loaded: checked before the visibility stage
    raw = _raw(tmp_path, [{"name": "a", "materials": {"mesh:lamp": {"exitance": [0.0] * 3}}}])
    with pytest.warns(UserWarning):
        config = parse_config(raw, tmp_path / "job.toml")
    names, exitance = ("light", "floor", "mesh:lamp"), np.array([[2.0] * 3, [0.0] * 3, [1.0] * 3])
    check_scenarios(config, names, exitance)
    with pytest.raises(ConfigError, match=r"#1 \(a\) \[scenarios.materials.\"mesh:lamp\"\]: no material of that name"):
        check_scenarios(config, names[:2], exitance[:2])
    on = config.replace(scenarios=(config.scenarios[0].__class__(
        "b", (config.scenarios[0].materials[0].__class__("mesh:lamp", exitance=(1.0, 1, 1)),)),))
    with pytest.raises(ConfigError, match=r"exitance: the material emits nothing in the job"):
        check_scenarios(on, names, np.array([[2.0] * 3, [0.0] * 3, [0.0] * 3]))


def _light_job(d, scenarios=(), materials=None, camera=True):
    """The light over a floor (``reference.lighting``) at resolution 16, R 8, with a camera and scenarios."""
    config, _ = lighting.light_over_floor(d, radius=8, rays=1024)
    raw = {"objects": [{"mesh": str(o.mesh), "material": o.material} for o in config.objects],
           "materials": materials or {"light": {"reflectance": [0.0] * 3, "exitance": [lighting.LIGHT_EXITANCE] * 3},
                                      "floor": {"reflectance": [0.5] * 3}},
           "voxelization": {"resolution": 16}, "visibility": {"radius": 8},
           "propagation": {"tolerance": 1e-7, "max_iterations": 500},
           "sensors": [{"name": "workplane", "axis": "y", "height": 0.8, "spacing": 1.0, "margin": 0.5,
                        "rays": 1024}],
           "cameras": [{"name": "view", "position": [0, 6, 9], "look_at": [0, 0, 0], "width": 48, "height": 32}]
           if camera else [],
           "scenarios": list(scenarios), "cluster": {"workers": 1}}
    return parse_config(raw, d / "job.toml")


LIGHT = lighting.LIGHT_EXITANCE
SCENARIOS = [
    # the job's own materials, written out: must give the job's B bit for bit
    {"name": "same", "materials": {"floor": {"reflectance": [0.5] * 3}}},
    {"name": "dim", "materials": {"light": {"exitance": [LIGHT / 2, LIGHT / 4, LIGHT / 8]},
                                  "floor": {"reflectance": [0.3, 0.5, 0.7]}}},
    {"name": "sky", "materials": {"light": {"exitance": [0.0] * 3}}, "scene": {"background": [2.0, 3.0, 4.0]}},
    {"name": "both", "scene": {"background": [2.0, 3.0, 4.0]}},
]


@pytest.fixture(scope="module")
def scenario_job(tmp_path_factory):
    d = tmp_path_factory.mktemp("scenarios")
    result = pipeline.run(_light_job(d, SCENARIOS), d / "job", verbose=False)
    return d, result


def _b(folder):
    return pipeline.open(folder).b


@slow
def test_each_scenario_has_its_own_folder_and_outputs(scenario_job):
    _, result = scenario_job
    root = result.job_dir
    assert set(result.scenarios) == {s["name"] for s in SCENARIOS}
    for name, solved in result.scenarios.items():
        folder = root / "scenarios" / name
        assert solved.folder == folder and solved.converged
        for f in ("radiosity.zarr", "scenario.toml", "surfaces.csv", "energy.json", "report.html", "sensors.csv",
                  "sensors/workplane.csv", "images/view.png", "images/view.exr", "images/view_lux.png"):
            assert (folder / f).exists(), (name, f)
        assert not (folder / "store.zarr").exists()  # the visibility is the job's, never copied
    rows = list(csv.DictReader(open(root / "scenarios.csv")))
    assert [r["scenario"] for r in rows] == [JOB_ROW, "same", "dim", "sky", "both"]
    by = {r["scenario"]: r for r in rows}
    assert float(by["dim"]["lux_mean"]) < float(by[JOB_ROW]["lux_mean"]) < float(by["both"]["lux_mean"])
    assert float(by["sky"]["emitted_r"]) == 0.0
    assert float(by["dim"]["emitted_g"]) == pytest.approx(float(by[JOB_ROW]["emitted_g"]) / 4, rel=1e-6)
    page = (root / "report.html").read_text()
    assert "href='scenarios/dim/report.html'" in page


@slow
def test_a_scenario_of_the_jobs_materials_gives_the_jobs_answer(scenario_job):
    _, result = scenario_job
    job, same = pipeline.open(result.job_dir), pipeline.open(result.job_dir / "scenarios" / "same")
    assert np.array_equal(job.b, same.b) and np.array_equal(job.h, same.h)
    a = np.load(result.job_dir / "sensors" / "workplane.npz")["irradiance"]
    b = np.load(result.job_dir / "scenarios" / "same" / "sensors" / "workplane.npz")["irradiance"]
    assert np.array_equal(a, b)


@slow
def test_a_scenario_equals_a_job_of_its_materials(scenario_job):
    # the 'dim' materials as a job of their own, traced again from scratch
    d, result = scenario_job
    mats = {"light": {"reflectance": [0.0] * 3, "exitance": [LIGHT / 2, LIGHT / 4, LIGHT / 8]},
            "floor": {"reflectance": [0.3, 0.5, 0.7]}}
    alone = pipeline.run(_light_job(d / "alone", materials=mats), d / "alone" / "job", verbose=False)
    assert not alone.visibility_reused
    assert np.array_equal(_b(alone.job_dir), _b(result.job_dir / "scenarios" / "dim"))
    assert np.array_equal(pipeline.open(alone.job_dir).h, pipeline.open(result.job_dir / "scenarios" / "dim").h)


@slow
def test_lights_and_sky_add_up(scenario_job):
    # B is linear in E and the sky at fixed reflectance: job (light) + sky (sky alone) = both
    _, result = scenario_job
    light, sky, both = (_b(result.job_dir), _b(result.job_dir / "scenarios" / "sky"),
                        _b(result.job_dir / "scenarios" / "both"))
    assert np.median(sky / np.maximum(both, 1e-30)) > 0.1  # the sky lights most of the floor's elements
    err = np.abs(light.astype(np.float64) + sky - both) / np.abs(both).max()
    assert err.max() < 1e-5, err.max()


@slow
def test_probe_and_export_read_a_scenario(scenario_job, tmp_path):
    _, result = scenario_job
    folder = result.job_dir / "scenarios" / "dim"
    (tmp_path / "p.pts").write_text("0 0.8 0 0 1 0\n1 0.8 1 0 1 0\n")
    run = subprocess.run([sys.executable, "-m", "pipeline.cli", "probe", str(folder), str(tmp_path / "p.pts"),
                          "--rays", "1024"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    dim = np.load(folder / "sensors" / "p.npz")["irradiance"]
    assert not (result.job_dir / "sensors" / "p.npz").exists()  # written into the scenario's folder only
    job = pipeline.open(result.job_dir).probe(np.array([[0, 0.8, 0], [1, 0.8, 1]]), [0, 1, 0], rays=1024)
    # the light's red at a half, green a quarter: the direct light dominates below it
    ratio = dim / job
    assert 0.4 < ratio[0, 0] < 0.6 and 0.2 < ratio[0, 1] < 0.3, ratio
    from pipeline.export import export

    out = export(folder, formats=("ply",), verbose=False)
    assert all(str(p).startswith(str(folder / "mesh")) for v in out.values() for p in v["paths"])


@slow
def test_adding_a_scenario_traces_nothing_and_keeps_the_others(tmp_path):
    first = pipeline.run(_light_job(tmp_path, SCENARIOS[1:2], camera=False), tmp_path / "job", verbose=False)
    before = {"job": _b(first.job_dir), "dim": _b(first.job_dir / "scenarios" / "dim")}
    again = pipeline.run(_light_job(tmp_path, SCENARIOS[1:3], camera=False), tmp_path / "job", verbose=False)
    assert again.visibility_reused and again.shards_computed == 0
    assert again.scenarios["dim"].iterations == first.scenarios["dim"].iterations  # resumed, converged
    assert np.array_equal(before["job"], _b(again.job_dir))
    assert np.array_equal(before["dim"], _b(again.job_dir / "scenarios" / "dim"))
    assert (again.job_dir / "scenarios" / "sky" / "radiosity.zarr").is_dir()
    # verify checks a scenario's results too, naming the scenario and the chunk
    chunk = next((again.job_dir / "scenarios" / "dim" / "radiosity.zarr" / "radiosity" / "B").rglob("c/*/*"))
    data = bytearray(chunk.read_bytes())
    data[len(data) // 2] ^= 0xFF
    chunk.write_bytes(bytes(data))
    run = subprocess.run([sys.executable, "-m", "pipeline.cli", "verify", str(again.job_dir)], capture_output=True,
                         text=True)
    assert run.returncode == 1, run.stdout + run.stderr
    assert "scenarios/dim radiosity/B chunk" in run.stdout, run.stdout
