"""The documentation matches the code: generated tables, a short README without history."""

import dataclasses
import re
import subprocess
from pathlib import Path

import pytest

from pipeline import config, doctables

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("rel, name, render", doctables.BLOCKS, ids=[b[1] for b in doctables.BLOCKS])
def test_generated_blocks_are_current(rel, name, render):
    text = (ROOT / rel).read_text()
    assert doctables.block(text, name) == render(), f"{rel} is stale: run python -m pipeline.doctables"


def test_rewrite_replaces_only_the_block():
    text = "a\n<!-- generated:store -->\nold\n<!-- /generated:store -->\nb\n"
    assert doctables.rewrite(text, "store", "new\n") == "a\n<!-- generated:store -->\nnew\n<!-- /generated:store -->\nb\n"
    with pytest.raises(ValueError):
        doctables.block("no markers", "config")


def test_config_table_declares_every_field_the_parser_fills():
    # the declared keys of each section are the fields of its dataclass, so a
    # field added to a spec without a KEYS row (or the reverse) fails here
    sections = {
        "[[objects]]": config.ObjectSpec,
        "[materials.NAME]": config.MaterialSpec,
        "[scene]": config.SceneSpec,
        "[voxelization]": config.VoxelizationSpec,
        "[visibility]": config.VisibilitySpec,
        "[propagation]": config.PropagationSpec,
        "[[cameras]]": config.CameraSpec,
        "[[sensors]]": config.SensorSpec,
        "[[scenarios]]": config.ScenarioSpec,
        "[scenarios.materials.NAME]": config.MaterialChange,
        "[scenarios.scene]": config.SceneSpec,
        "[cluster]": config.ClusterSpec,
    }
    # fields that are a table's own name, or sub-tables declared as sections of their own
    not_keys = {config.MaterialSpec: {"name"}, config.MaterialChange: {"name"},
                config.ScenarioSpec: {"materials", "scene"}}
    assert {k.section for k in config.KEYS} == set(sections)
    for section, cls in sections.items():
        fields = {f.name for f in dataclasses.fields(cls)} - not_keys.get(cls, set())
        assert {k.key for k in config.KEYS if k.section == section} == fields, section
    top = {f.name for f in dataclasses.fields(config.JobConfig)} - {"source"}
    assert config._TOP_KEYS == top


def test_declared_defaults_are_the_dataclass_defaults():
    sections = {"[scene]": config.SceneSpec, "[scenarios.scene]": config.SceneSpec,
                "[voxelization]": config.VoxelizationSpec,
                "[visibility]": config.VisibilitySpec, "[propagation]": config.PropagationSpec,
                "[cluster]": config.ClusterSpec}
    for key in config.KEYS:
        if key.section in sections:
            assert getattr(sections[key.section], key.key) == key.default, (key.section, key.key)


README = (ROOT / "README.md").read_text()


def test_readme_is_short():
    assert len(README.splitlines()) <= 300


def test_readme_has_no_history():
    dates = re.findall(r"\b1[12]-[0-3][0-9]\b", README)
    assert not dates, f"dates in README.md: {dates}"
    log = subprocess.run(["git", "log", "--format=%H"], cwd=ROOT, capture_output=True, text=True)
    if log.returncode != 0:
        pytest.skip("not a git checkout")
    commits = log.stdout.split()
    hashes = [h for h in re.findall(r"\b[0-9a-f]{7,40}\b", README) if any(c.startswith(h) for c in commits)]
    assert not hashes, f"commit hashes in README.md: {hashes}"


def test_readme_headline_block_is_there():
    assert README.count("<!-- headline:begin -->") == 1 and README.count("<!-- headline:end -->") == 1
