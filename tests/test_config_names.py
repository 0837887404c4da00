"""The resolved config round-trips for any strings, and names that become files cannot leave the job directory.

Property-based (hypothesis) on the pure config functions: for generated
configs, mesh paths, material, camera and scheduler names, ``load(dump(c))
== c``, or the config is refused in one line naming the key.  One slow test
runs a job whose mesh path and names are hostile, and resumes it.
"""

import math
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from pipeline import tomlwrite
from pipeline.config import (
    STEM_MAX_CHARS, CameraSpec, ConfigError, dump_config, file_stem_problem, load_config, parse_config,
)
from pipeline.errors import UserError
from pipeline.images import path_inside

# small example counts: the fast tier's budget (docs/testing.md); the @example and
# HOSTILE cases carry the known attacks, the generated ones look for new ones
FAST = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])

HOSTILE = [
    "'", '"', "\\", "\n", "]", "[[objects]]", 'x"\n[[objects]]\nmesh = "/etc/passwd"\n#', "a\\\"b", "\t", "\r\n",
    "\x00", "\x1f", "\x7f", "\u2028", "caméra", "相机", "📷", "e\u0301", "../x", "/abs/path", "..", ".", "",
    "a/b", "a\\b", ".hidden", "-rf", "CON", "nul.txt", "x" * (STEM_MAX_CHARS + 1), "front ",
]

# any Unicode scalar value: what a TOML file (UTF-8) can hold
text = st.text(st.characters(blacklist_categories=("Cs",)), max_size=30)
names = st.one_of(st.sampled_from(HOSTILE), text, st.text(st.characters(whitelist_categories=("L", "Nd")) | st.sampled_from("_-.+ "), min_size=1, max_size=20))
# a file name Linux allows: no '/', no NUL, not '.' or '..', at most 255 bytes
file_names = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="/\x00"), min_size=1, max_size=40).filter(
    lambda s: s not in (".", "..") and len(s.encode()) <= 200)
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
unit = st.floats(0.0, 1.0, exclude_max=True)
vector = st.tuples(finite, finite, finite)


@pytest.fixture(scope="module")
def meshdir(tmp_path_factory):
    return tmp_path_factory.mktemp("meshes")


def mesh_file(folder: Path, name: str) -> str:
    path = folder / name
    if not path.exists():
        path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    return str(path)


def one_line_naming(err: ConfigError, where: str) -> bool:
    message = str(err)
    return "\n" not in message and "\r" not in message and where in message


# ----------------------------------------------------------------------------
# the writer


toml_values = st.recursive(
    st.booleans() | st.integers(-(2**63), 2**63 - 1) | st.floats(allow_nan=False) | text,
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(text, inner, max_size=3),
    max_leaves=12,
)


@FAST
@given(st.dictionaries(text, toml_values, max_size=4))
@example({"a": {"b": [{"c": 1}, {"c": 2, "d": {"e": "]"}}]}, "": {"'": '"'}})
@example({"x": [1.5, -0.0, 5e-324, 1.7976931348623157e308, float("inf"), float("-inf"), 1e16, 1e-5]})
def test_writer_round_trips(doc):
    assert tomllib.loads(tomlwrite.dumps(doc, header="a\nheader")) == doc


def test_writer_special_floats_and_refusals():
    doc = tomllib.loads(tomlwrite.dumps({"n": float("nan"), "i": float("inf"), "m": float("-inf")}))
    assert math.isnan(doc["n"]) and doc["i"] == math.inf and doc["m"] == -math.inf
    with pytest.raises(ValueError, match="a.b: .* 64-bit"):
        tomlwrite.dumps({"a": {"b": 2**63}})
    with pytest.raises(ValueError, match="lone surrogate"):
        tomlwrite.dumps({"a": "\udcff"})
    with pytest.raises(TypeError, match="a: TOML has no value for NoneType"):
        tomlwrite.dumps({"a": None})


# ----------------------------------------------------------------------------
# configs


@st.composite
def raw_configs(draw, folder):
    """A parsed TOML document of a config (what tomllib gives), with generated names and values."""
    mats = draw(st.dictionaries(text, st.fixed_dictionaries({"reflectance": st.tuples(unit, unit, unit).map(list),
                                                              "exitance": st.tuples(*[st.floats(0, 1e6)] * 3).map(list)}),
                                max_size=3))
    objects = []
    for _ in range(draw(st.integers(1, 3))):
        obj = {"mesh": mesh_file(folder, draw(file_names))}
        if mats and draw(st.booleans()):
            obj["material"] = draw(st.sampled_from(sorted(mats)))
        objects.append(obj)
    cameras = []
    for _ in range(draw(st.integers(0, 2))):
        cam = {"position": [0.0, 0.0, -5.0], "look_at": list(draw(st.tuples(*[st.floats(-10, 10)] * 2))) + [0.0],
               "fov": draw(st.floats(0.0, 179.0, exclude_min=True)), "width": draw(st.integers(1, 16384))}
        if draw(st.booleans()):
            cam["name"] = draw(names)
        cameras.append(cam)
    raw = {
        "objects": objects,
        "materials": mats,
        "scene": {"background": list(draw(st.tuples(*[st.floats(0, 1e300)] * 3)))},
        "visibility": {"radius": draw(st.floats(1.0, 200.0)), "method": draw(st.sampled_from(["walk", "parallel"]))},
        "propagation": {"tolerance": draw(st.floats(0.0, 1.0, exclude_min=True)), "anderson": draw(st.integers(0, 8))},
        "cameras": cameras,
        "cluster": {"workers": draw(st.integers(0, 2**62))},
    }
    if draw(st.booleans()):
        raw["cluster"]["scheduler"] = draw(text)
    return raw


@FAST
@given(data=st.data())
def test_load_dump_is_the_identity(meshdir, tmp_path_factory, data):
    raw = data.draw(raw_configs(meshdir))
    source = meshdir / "job.toml"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # materials no object names
        try:
            config = parse_config(raw, source)
        except ConfigError as err:
            # the only values drawn to be refused are camera names
            bad = [n for n, cam in enumerate(raw["cameras"]) if "name" in cam and file_stem_problem(cam["name"])]
            assert bad or "duplicate camera name" in str(err), err
            assert one_line_naming(err, "[[cameras]] #") and " name: " in str(err)
            return
        text = dump_config(config)
        resolved = tmp_path_factory.mktemp("job") / "config.toml"
        resolved.write_text(text, encoding="utf-8")
        again = load_config(resolved)
    assert again.replace(source=config.source) == config
    # exactly the objects and cameras written: no string opened a table of its own
    assert len(tomllib.loads(text)["objects"]) == len(raw["objects"])
    for cam in config.cameras:
        assert file_stem_problem(cam.name) is None


@pytest.mark.parametrize("name", HOSTILE)
def test_hostile_camera_names(meshdir, name):
    raw = {"objects": [{"mesh": mesh_file(meshdir, "m.obj")}],
           "cameras": [{"name": name, "position": [0, 0, -5], "look_at": [0, 0, 0]}]}
    problem = file_stem_problem(name)
    if problem is None:
        config = parse_config(raw, meshdir / "job.toml")
        again = parse_config(tomllib.loads(dump_config(config)), meshdir / "job.toml")
        assert again == config and again.cameras[0].name == name
    else:
        with pytest.raises(ConfigError) as err:
            parse_config(raw, meshdir / "job.toml")
        assert one_line_naming(err.value, "[[cameras]] #1 name: ")


def test_stem_rule():
    for ok in ["front", "Vue_1", "caméra 2", "相机", "a.b-c+d", "x" * STEM_MAX_CHARS]:
        assert file_stem_problem(ok) is None, ok
    for bad in ["", "../x", "/abs", "a/b", "a\\b", ".hidden", "-rf", "a..b", "end.", "end ", "CON", "com1.x", "tab\t",
                "nul\x00", "📷", "x" * (STEM_MAX_CHARS + 1), "相" * STEM_MAX_CHARS]:
        assert file_stem_problem(bad), bad


def test_case_insensitive_duplicates_refused(meshdir):
    cam = {"position": [0, 0, -5], "look_at": [0, 0, 0]}
    raw = {"objects": [{"mesh": mesh_file(meshdir, "m.obj")}], "cameras": [{"name": "Front", **cam}, {"name": "front", **cam}]}
    with pytest.raises(ConfigError, match=r"\[\[cameras\]\] #2 name: duplicate camera name 'front'"):
        parse_config(raw, meshdir / "job.toml")


def test_mesh_path_with_quotes_resumes(tmp_path):
    # the resolved config of a job is what `resume` loads
    folder = tmp_path / "it's \"quoted\" ]\n[[objects]]"
    folder.mkdir()
    mesh = mesh_file(folder, "box's \"mesh\".obj")
    config = parse_config({"objects": [{"mesh": mesh, "material": 'grey "1"\n'}],
                           "materials": {'grey "1"\n': {"reflectance": [0.5, 0.5, 0.5]}},
                           "cluster": {"scheduler": 'tcp://"h":1'}}, tmp_path / "job.toml")
    (tmp_path / "config.toml").write_text(dump_config(config), encoding="utf-8")
    again = load_config(tmp_path / "config.toml")
    assert again.replace(source=config.source) == config and str(again.objects[0].mesh) == mesh


def test_cli_refuses_a_bad_camera_name_in_one_line(tmp_path, meshdir):
    from click.testing import CliRunner

    from pipeline import cli

    path = tmp_path / "job.toml"
    path.write_text(tomlwrite.dumps({"objects": [{"mesh": mesh_file(meshdir, "m.obj"), "material": "m"}],
                                     "materials": {"m": {"reflectance": [0.5, 0.5, 0.5]}},
                                     "cameras": [{"name": "../../x", "position": [0, 0, -5], "look_at": [0, 0, 0]}]}))
    result = CliRunner().invoke(cli.main, ["run", str(path), "--out", str(tmp_path / "job")])
    assert result.exit_code != 0 and "Traceback" not in result.output
    (line,) = [line for line in result.output.splitlines() if "[[cameras]]" in line]
    assert "[[cameras]] #1 name: " in line and "'../../x'" in line
    assert not (tmp_path / "job").exists() and not (tmp_path.parent / "x.exr").exists()


# ----------------------------------------------------------------------------
# nothing outside the job directory


@FAST
@given(name=names)
def test_accepted_stems_stay_in_their_folder(tmp_path_factory, name):
    root = tmp_path_factory.getbasetemp() / "root"
    if file_stem_problem(name) is None:
        for suffix in (".exr", ".png"):
            path = path_inside(root, "images", name + suffix)
            assert path.resolve().parent == (root / "images").resolve() and path.name == name + suffix
    else:
        try:
            path = path_inside(root, "images", name + ".exr")
        except (UserError, ValueError):  # ValueError: a NUL in a path
            return
        assert path.resolve().is_relative_to(root.resolve())


def test_python_built_bad_names_refused_before_writing(tmp_path, meshdir):
    config = parse_config({"objects": [{"mesh": mesh_file(meshdir, "m.obj")}]}, meshdir / "job.toml")
    for name in ["../../x", "/abs/path", "a/b", "..", "x\n[[objects]]"]:
        bad = config.replace(cameras=(CameraSpec(name=name, position=(0, 0, -5), look_at=(0, 0, 0)),))
        with pytest.raises(ConfigError, match=r"\[\[cameras\]\] #1 name: "):
            dump_config(bad)
    twins = config.replace(cameras=tuple(CameraSpec(name=n, position=(0, 0, -5), look_at=(0, 0, 0)) for n in ("A", "a")))
    with pytest.raises(ConfigError, match=r"\[\[cameras\]\] #2 name: duplicate camera name 'a'"):
        dump_config(twins)
    for name in ["../../x", "/abs/path", "../../job2/x"]:
        # the render's own guard, for a caller that skips the dump
        bad = config.replace(cameras=(CameraSpec(name=name, position=(0, 0, -5), look_at=(0, 0, 0)),))
        from pipeline.stages.render import render_stage
        from pipeline.stores import JobDir

        job = JobDir(tmp_path / "job")
        with pytest.raises(UserError, match="outside the job directory"):
            render_stage(bad, job, None, np.zeros((1, 3)), verbose=False)
    assert not any(p.suffix in (".exr", ".png") for p in tmp_path.rglob("*"))


def test_planted_link_refused(tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    root = tmp_path / "job"
    root.mkdir()
    (root / "images").symlink_to(outside)
    with pytest.raises(UserError, match="outside the job directory"):
        path_inside(root, "images", "front.exr")


# ----------------------------------------------------------------------------
# end to end


@pytest.mark.slow
def test_hostile_names_job_runs_and_resumes(tmp_path):
    import pipeline
    from reference.scenes import quad

    folder = tmp_path / "it's \"a\" [[objects]] ☀"
    folder.mkdir()
    light = quad(folder / "light's.obj", [[-1, 4, -1], [1, 4, -1], [1, 4, 1], [-1, 4, 1]])
    floor = quad(folder / 'floor "2".obj', [[-4, 0, -4], [-4, 0, 4], [4, 0, 4], [4, 0, -4]])
    raw = {
        "objects": [{"mesh": str(light), "material": 'light "hot"'}, {"mesh": str(floor), "material": "floor\n]"}],
        "materials": {'light "hot"': {"reflectance": [0.0, 0.0, 0.0], "exitance": [10.0, 10.0, 10.0]},
                      "floor\n]": {"reflectance": [0.5, 0.5, 0.5]}},
        "voxelization": {"resolution": 12},
        "visibility": {"radius": 6, "method": "walk"},
        "propagation": {"max_iterations": 20},
        "cameras": [{"name": "vue générale", "position": [0, 6, -6], "look_at": [0, 0, 0], "width": 16, "height": 16}],
        "cluster": {"workers": 1},
    }
    config = parse_config(raw, tmp_path / "job.toml")
    first = pipeline.run(config, tmp_path / "job", verbose=False)
    again = pipeline.resume(tmp_path / "job", verbose=False)
    assert load_config(tmp_path / "job" / "config.toml").replace(source=config.source) == config
    import zarr

    b = [np.asarray(zarr.open_group(str(r.job_dir / "store.zarr"), mode="r")["radiosity/B"][...]) for r in (first, again)]
    assert np.array_equal(*b) and b[0].max() > 0
    assert [p.name for pair in again.images for p in pair] == ["vue générale.exr", "vue générale.png"]
