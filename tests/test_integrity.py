"""Checksums and manifests of the job store: damage is found, named, never used, and computed again.

Fast: the crc32c and manifest checks of one chunk, the checked reads of the
sweeps, the checkpoint's checksum and its fallback.  Slow: a small job of
each method, each kind of damage on every visibility array and on the
checkpoint, then ``resume``: B bit-identical to the undamaged run.
"""

import json
import random
import shutil
import types
from pathlib import Path

import numpy as np
import pytest
import zarr

from bench.damage import KINDS, before_propagation, damage, radiosity, small_config, target_files
from pipeline import schema
from pipeline.chunks import ChunkSource, RowChunks, chunk_path, read_rows_chunk, blosc_for
from pipeline.integrity import ChunkDamage, Damaged, check_entry, check_whole_array, chunk_entry, payload
from pipeline.stores import JobDir, load_checkpoint, save_checkpoint, write_array


@pytest.fixture
def small_store(tmp_path):
    group = zarr.open_group(str(tmp_path / "store.zarr"), mode="a", zarr_format=3)
    data = np.arange(600, dtype=np.int32).reshape(200, 3) % 97
    arr = write_array(group, schema.VOXELS_IJK, data, chunks=(64, 3))
    return tmp_path / "store.zarr", arr, data


def test_every_chunk_ends_in_its_crc32c_and_the_manifest_lists_it(small_store):
    store, arr, data = small_store
    path = chunk_path(store, schema.VOXELS_IJK, (1, 0))
    raw = path.read_bytes()
    entry = arr.attrs["manifest"]["c/1/0"]
    assert entry == chunk_entry(path) == [len(raw), int.from_bytes(raw[-4:], "little")]
    assert bytes(payload(raw, entry)) == raw[:-4]
    assert check_whole_array(store, arr, schema.VOXELS_IJK.name) == []
    assert np.array_equal(zarr.open_array(str(store), path=schema.VOXELS_IJK.name)[...], data)


@pytest.mark.parametrize("kind", KINDS)
def test_each_kind_of_damage_is_found_in_a_chunk(small_store, kind):
    store, arr, _ = small_store
    path = chunk_path(store, schema.VOXELS_IJK, (2, 0))
    entry = arr.attrs["manifest"]["c/2/0"]
    damage(path, kind, random.Random(3))
    assert check_entry(path, entry, full=True)
    problems = check_whole_array(store, arr, schema.VOXELS_IJK.name)
    assert [k for k, _ in problems] == ["c/2/0"]


def test_a_file_where_the_manifest_records_the_fill_value_is_damage(tmp_path):
    path = tmp_path / "0"
    assert check_entry(path, None) is None
    path.write_bytes(b"x" * 10)
    assert "fill value" in check_entry(path, None)
    with pytest.raises(Damaged):
        payload(b"abc")


def _walk_like(tmp_path):
    # a row-chunked int32 array with the walk's codec chain, and its manifest as the shards record it
    group = zarr.open_group(str(tmp_path / "store.zarr"), mode="a", zarr_format=3)
    arr = group.create_array(schema.VISIBILITY_HITS.name, shape=(10, 4), dtype="int32", chunks=(4, 4), fill_value=-2,
                             compressors=schema.VISIBILITY_HITS.compressors())
    data = np.arange(40, dtype=np.int32).reshape(10, 4)
    arr[...] = data
    store = tmp_path / "store.zarr"
    chunks = {f"c/{c}/0": (chunk_entry(chunk_path(store, schema.VISIBILITY_HITS, (c, 0))), 7 + c) for c in range(3)}
    return store, arr, data, chunks


def test_the_sweeps_reads_check_each_chunk_and_name_array_chunk_and_shard(tmp_path):
    store, arr, data, chunks = _walk_like(tmp_path)
    source = ChunkSource(store, schema.VISIBILITY_HITS, chunks)
    local = types.SimpleNamespace(buf=None)
    got = np.concatenate([read_rows_chunk(arr, source, blosc_for(arr), (c, 0), min(4, 10 - 4 * c), local)
                          for c in range(3)])
    assert np.array_equal(got, data)
    path = chunk_path(store, schema.VISIBILITY_HITS, (1, 0))
    damage(path, "flip one bit", random.Random(0))
    with pytest.raises(ChunkDamage) as err:
        read_rows_chunk(arr, source, blosc_for(arr), (1, 0), 4, local)
    assert err.value.shard == 8 and err.value.array == "visibility/hits" and err.value.key == "c/1/0"
    assert "visibility/hits chunk c/1/0 of visibility shard 8" in str(err.value) and str(path) in str(err.value)
    path.unlink()
    with pytest.raises(ChunkDamage, match="missing"):
        read_rows_chunk(arr, source, blosc_for(arr), (1, 0), 4, local)
    # the parallel store's reader: the same checks through the shards' manifests
    reader = RowChunks(arr, store, schema.VISIBILITY_HITS, [(0, 0, 4)], {})
    with pytest.raises(ChunkDamage, match="no finished shard"):
        reader.read(0, 0, 0, 4)


def _state(n, seed):
    rng = np.random.default_rng(seed)
    return {"b": rng.random((n, 3)), "x1": rng.random((n, 3))}


def test_a_damaged_checkpoint_is_set_aside_and_the_one_before_used(tmp_path, capsys):
    job = JobDir(tmp_path)
    states = [_state(5, i) for i in range(3)]
    for it, st in enumerate(states, start=1):
        save_checkpoint(job, "k", it, st, [{"iteration": i} for i in range(1, it + 1)])
    assert sorted(p.name for p in job.state.glob("*.npz")) == ["checkpoint-000002.npz", "checkpoint-000003.npz"]
    it, st, hist = load_checkpoint(job, "k", 5)
    assert it == 3 and np.array_equal(st["b"], states[2]["b"]) and len(hist) == 3

    damage(job.state / "checkpoint-000003.npz", "flip one bit", random.Random(1))
    it, st, hist = load_checkpoint(job, "k", 5, verbose=True)
    assert it == 2 and np.array_equal(st["x1"], states[1]["x1"]) and [h["iteration"] for h in hist] == [1, 2]
    assert (job.state / "checkpoint-000003.npz.damaged").is_file()
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and "checkpoint of sweep 3" in out[0] and "sweep 2" in out[0]
    assert load_checkpoint(job, "k", 5)[0] == 2  # the one used is now the current one

    # a damaged checkpoint.json vouches for nothing: set aside, from sweep 0, never BadZipFile
    path = job.state / "checkpoint.json"
    path.write_text(path.read_text().replace('"iteration": 2', '"iteration": 3', 1))
    assert load_checkpoint(job, "k", 5) is None
    assert (job.state / "checkpoint.json.damaged").is_file() and len(job.damage) == 2


# ----------------------------------------------------------------------------
# end to end


@pytest.fixture(scope="module")
def jobs(tmp_path_factory):
    import pipeline

    tmp = tmp_path_factory.mktemp("integrity")
    out = {}
    for method in ("walk", "parallel"):
        job = tmp / method
        pipeline.run(small_config(tmp, method), job, verbose=False)
        out[method] = (job, before_propagation(job, tmp / f"{method}-fresh"), radiosity(job))
    return out


def _owner(job, array, path):
    # the shard whose marker lists chunk file ``path``
    for marker in Path(job, "state", "visibility").rglob("*.done"):
        info = json.loads(marker.read_text())
        rel = path.relative_to(Path(job, "store.zarr", *array.split("/"))).as_posix()
        if rel in info["chunks"].get(array, {}):
            return info["shard"]
    return None


ARRAYS = {"walk": ["visibility/hits", "visibility/back_weight"],
          "parallel": ["visibility/lines", "visibility/line_counts", "visibility/line_heads", "visibility/back_weight"]}


@pytest.mark.slow
@pytest.mark.parametrize("method", ["walk", "parallel"])
@pytest.mark.parametrize("kind", KINDS)
def test_damage_to_every_visibility_array_is_found_and_retraced(jobs, tmp_path, method, kind):
    import pipeline
    from pipeline.integrity import verify_job

    _, fresh, reference = jobs[method]
    job = tmp_path / "job"
    shutil.copytree(fresh, job)
    rng = random.Random(f"{method}-{kind}")
    used = set()
    for array in ARRAYS[method]:  # one chunk of each array, each of another shard
        path = rng.choice([p for p in target_files(job, array) if _owner(job, array, p) not in used])
        used.add(_owner(job, array, path))
        damage(path, kind, rng)
    assert len(used) == len(ARRAYS[method])
    report = verify_job(job)
    assert set(report.retrace) == used
    result = pipeline.resume(job, verbose=False)
    assert len(result.damage) == len(used) and result.shards_computed == len(used)
    assert all(f"shard {s}" in " ".join(result.damage) for s in used)
    assert np.array_equal(radiosity(job), reference)
    assert verify_job(job).clean


@pytest.mark.slow
@pytest.mark.parametrize("kind", KINDS)
def test_damage_to_the_checkpoint_is_set_aside(jobs, tmp_path, kind):
    import pipeline

    done, _, reference = jobs["walk"]
    job = tmp_path / "job"
    shutil.copytree(done, job)
    newest = target_files(job, "checkpoint")[0]
    damage(newest, kind, random.Random(kind))
    result = pipeline.resume(job, verbose=False)
    assert len(result.damage) == 1 and newest.name in result.damage[0]
    assert result.iterations == int(newest.stem.split("-")[1])  # the one sweep lost is done again
    assert np.array_equal(radiosity(job), reference)


@pytest.mark.slow
def test_a_relight_verifies_the_store_it_reuses(jobs, tmp_path):
    import pipeline

    done, _, _ = jobs["parallel"]
    job = tmp_path / "job"
    shutil.copytree(done, job)
    target_files(job, "visibility/lines")[0].unlink()
    relit = small_config(tmp_path, "parallel")
    relit.write_text(relit.read_text().replace("exitance = [53.407, 37.699, 12.566]", "exitance = [10.0, 20.0, 30.0]"))
    result = pipeline.run(relit, job, verbose=False)
    assert result.shards_computed == 1 and "missing" in result.damage[0]
    clean = tmp_path / "clean"
    shutil.copytree(done, clean)
    pipeline.run(relit, clean, verbose=False)
    assert np.array_equal(radiosity(job), radiosity(clean))


@pytest.mark.slow
def test_verify_command_exit_status(jobs, tmp_path):
    from click.testing import CliRunner

    from pipeline.cli import main

    done, _, _ = jobs["walk"]
    job = tmp_path / "job"
    shutil.copytree(done, job)
    runner = CliRunner()
    clean = runner.invoke(main, ["verify", str(job)])
    assert clean.exit_code == 0 and "nothing damaged" in clean.output
    damage(target_files(job, "visibility/hits")[1], "truncate", random.Random(0))
    bad = runner.invoke(main, ["verify", str(job)])
    assert bad.exit_code == 1 and "retrace    shard 0" in bad.output and "visibility/hits chunk c/1/0" in bad.output
    assert runner.invoke(main, ["verify", str(tmp_path)]).exit_code == 2
