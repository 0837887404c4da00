"""Config copies for the benches: a scene config with overrides, written beside the results.

Scene configs are never edited: each run gets a copy with its overrides
(resolution, R, methods) and absolute mesh paths, checked to read back equal.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import time
import tomllib
from fractions import Fraction
from pathlib import Path

import click

ROOT = Path(__file__).resolve().parents[1]
GENERATOR = ROOT / "configs" / "living_room" / "make_living_room.py"


def fraction_label(s: Fraction) -> str:
    return str(s.numerator) if s.denominator == 1 else f"{s.numerator}/{s.denominator}"


def toml_key(k) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{toml_key(k)} = {toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} values to TOML")


def _is_table_array(v) -> bool:
    return isinstance(v, list) and v and all(isinstance(x, dict) for x in v)


def dump_toml(doc: dict) -> str:
    """A small TOML writer for what tomllib reads from a job config."""
    lines = []

    def emit(path, table, array=False):
        if path:
            name = ".".join(toml_key(k) for k in path)
            lines.extend(["", f"[[{name}]]" if array else f"[{name}]"])
        for k, v in table.items():
            if not isinstance(v, dict) and not _is_table_array(v):
                lines.append(f"{toml_key(k)} = {toml_value(v)}")
        for k, v in table.items():
            if isinstance(v, dict):
                emit(path + [k], v)
            elif _is_table_array(v):
                for item in v:
                    emit(path + [k], item, array=True)

    emit([], doc)
    return "\n".join(lines).lstrip("\n") + "\n"


def config_copy(source: Path, dest: Path, overrides: dict) -> Path:
    """Write ``source`` with ``overrides`` {(table, key): value} to ``dest``; mesh paths made absolute."""
    doc = tomllib.loads(source.read_text())
    for obj in doc.get("objects", []):
        if isinstance(obj, dict) and isinstance(obj.get("mesh"), str) and not Path(obj["mesh"]).is_absolute():
            obj["mesh"] = str((source.parent / obj["mesh"]).resolve())
    for (table, key), value in overrides.items():
        doc.setdefault(table, {})[key] = value
    text = dump_toml(doc)
    if tomllib.loads(text) != doc:
        raise RuntimeError(f"{dest}: the TOML writer did not round-trip {source}")
    what = ", ".join(f"[{t}] {k} = {toml_value(v)}" for (t, k), v in overrides.items()) or "no overrides"
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text(f"# written by bench.scale_config from {source}: {what}; mesh paths made absolute\n\n" + text)
    return dest


def check_config(path: Path):
    """The loader's error message for ``path``, or None if it loads."""
    from pipeline.config import ConfigError, load_config

    try:
        load_config(path)
    except ConfigError as err:
        return str(err)
    return None


def living_room_config(scale: Fraction, out: Path) -> Path:
    """The living room at ``scale`` (voxel-count factor), generated under ``out/scenes``; its TOML config."""
    if not GENERATOR.is_file():
        raise click.ClickException(f"{GENERATOR} does not exist (yet): use --config PATH")
    folder = out / "scenes" / f"living_room-s{fraction_label(scale).replace('/', '_')}"
    cmd = [sys.executable, str(GENERATOR), "--scale", fraction_label(scale), "--out", str(folder)]
    started = time.time() - 1.0
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if proc.returncode:
        raise click.ClickException(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stdout}{proc.stderr}")
    tomls = [p for p in folder.glob("*.toml") if p.stat().st_mtime >= started]
    if len(tomls) != 1:
        raise click.ClickException(f"{folder}: expected the generator to write one TOML config, found {[p.name for p in tomls]}")
    return tomls[0]
