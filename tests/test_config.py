"""Config errors name the file and the key; the CLI prints them without a traceback."""

import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.config import ConfigError, dump_config, load_config

ROOT = Path(__file__).resolve().parents[1]
CORNELL = ROOT / "configs" / "cornell_box" / "cornell_box.toml"


def write(tmp_path, text):
    (tmp_path / "box.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    path = tmp_path / "job.toml"
    path.write_text(text)
    return path


GOOD = """
[[objects]]
mesh = "box.obj"
material = "grey"
[materials.grey]
reflectance = [0.5, 0.5, 0.5]
"""


@pytest.mark.parametrize(
    "extra, where",
    [
        ("[visibility]\nradius = -3\n", "[visibility] radius"),
        ("[visibility]\nshard_voxels = 1000\nchunk_voxels = 300\n", "[visibility] shard_voxels"),
        ("[voxelization]\nresolution = 'big'\n", "[voxelization] resolution"),
        ("[propagation]\nmethod = 'sor'\n", "[propagation] method"),
        ("[propagation]\ntolerance = 0\n", "[propagation] tolerance"),
        ("[propagation]\nmax_iteration = 3\n", "[propagation] max_iteration"),
        ("[[cameras]]\nposition = [0, 0, 0]\nlook_at = [0, 0, 0]\n", "[[cameras]] #1 look_at"),
        ("[[cameras]]\nposition = [0, 0, 0]\nlook_at = [0, 1, 0]\n", "[[cameras]] #1 up"),
        ("[[cameras]]\nlook_at = [0, 1, 0]\n", "[[cameras]] #1 position"),
        ("[materials.hot]\nreflectance = [0.5, 1.0, 0.5]\n", "[materials.hot] reflectance"),
        ("[materials.hot]\nreflectance = [0.5, 0.5, 0.5]\nexitance = [1, -1, 0]\n", "[materials.hot] exitance"),
        ("[typo]\n", "unknown top-level key 'typo'"),
        ("[propagation]\nanderson = -1\n", "[propagation] anderson: must be >= 0"),
        ("[propagation]\nanderson = 2.5\n", "[propagation] anderson: must be an integer"),
    ],
)
def test_errors_name_file_and_key(tmp_path, extra, where):
    path = write(tmp_path, GOOD + extra)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert str(path) in str(err.value) and where in str(err.value)


def test_missing_mesh_and_material(tmp_path):
    path = write(tmp_path, GOOD.replace("box.obj", "nope.obj"))
    with pytest.raises(ConfigError, match=r"\[\[objects\]\] #1 mesh: file not found: .*nope.obj"):
        load_config(path)
    path = write(tmp_path, GOOD.replace('material = "grey"', 'material = "gray"'))
    with pytest.raises(ConfigError, match=r"material: no \[materials.gray\] table \(defined: grey\)"):
        load_config(path)
    path = write(tmp_path, "[[objects]\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(path)


def test_dump_round_trips(tmp_path):
    config = load_config(CORNELL)
    path = tmp_path / "resolved.toml"
    path.write_text(dump_config(config))
    again = load_config(path)
    assert again.replace(source=config.source) == config


def test_cli_reports_config_errors_without_traceback(tmp_path):
    path = write(tmp_path, GOOD + "[visibility]\nradius = 0\n")
    proc = subprocess.run(
        [sys.executable, "-m", "pipeline.cli", "run", str(path), "--out", str(tmp_path / "job")],
        capture_output=True, text=True, cwd=ROOT,
    )
    assert proc.returncode != 0
    assert "[visibility] radius: must be >= 1.0, got 0" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "job" / "store.zarr").exists()
