"""End to end through a dask LocalCluster: Cornell box, shards, kill -9 and resume, relight."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zarr

import pipeline
from pipeline import schema
from pipeline.config import load_config
from pipeline.images import read_exr
from pipeline.stores import visibility_rows
from reference.scenes import cornell_parts_config as cornell_config

ROOT = Path(__file__).resolve().parents[1]
PARTS = ROOT / "configs" / "cornell_box" / "parts"
pytestmark = pytest.mark.slow


def store(job):
    return zarr.open_group(str(Path(job) / "store.zarr"), mode="r")


def test_cornell_box_end_to_end(tmp_path):
    result = pipeline.run(cornell_config(tmp_path), tmp_path / "job", verbose=False)
    assert result.converged and result.voxels > 3000
    g = store(result.job_dir)
    b = g[schema.RADIOSITY_B.name][...]
    pos = g[schema.VOXELS_POSITION.name][...]
    normal = g[schema.VOXELS_NORMAL.name][...]
    n = len(b)
    assert g[schema.VOXELS_IJK.name].shape == (n, 3) and g[schema.VOXELS_IJK.name].dtype == np.int32
    assert g[schema.VOXELS_MATERIAL.name].shape == (n,) and g[schema.VISIBILITY_HITS.name].shape[0] == n
    assert np.isfinite(b).all() and (b >= 0).all()
    # colour bleeding: the floor next to the red wall (x ~ 550) is redder than next to the green one (x ~ 0)
    floor = (normal[:, 1] > 0.9) & (pos[:, 1] < 20)
    red_side = floor & (pos[:, 0] > 450)
    green_side = floor & (pos[:, 0] < 100)
    redness = lambda sel: b[sel, 0].mean() / b[sel, 1].mean()
    assert redness(red_side) > 1.1 * redness(green_side)
    # images: a linear EXR and a PNG per camera
    (exr, png), = result.images
    img = read_exr(exr)
    assert img.shape == (48, 48, 3) and img.max() > 0 and png.stat().st_size > 100
    # the red wall is on the left of the image, the green one on the right
    left, right = img[20:28, 2:6].mean(axis=(0, 1)), img[20:28, -6:-2].mean(axis=(0, 1))
    assert left[0] > left[1] and right[1] > right[0]


def test_one_shard_equals_many_shards(tmp_path):
    one = pipeline.run(cornell_config(tmp_path, "one.toml", shard=16384), tmp_path / "one", verbose=False)
    many = pipeline.run(cornell_config(tmp_path, "many.toml", shard=256), tmp_path / "many", verbose=False)
    a, b = store(one.job_dir), store(many.job_dir)
    assert len(list((one.job_dir / "state" / "visibility").glob("*/*.done"))) == 1
    assert len(list((many.job_dir / "state" / "visibility").glob("*/*.done"))) > 10
    assert np.array_equal(a[schema.VISIBILITY_HITS.name][...], b[schema.VISIBILITY_HITS.name][...])
    assert np.array_equal(a[schema.RADIOSITY_B.name][...], b[schema.RADIOSITY_B.name][...])


def test_parallel_one_shard_equals_many_shards(tmp_path):
    one = pipeline.run(cornell_config(tmp_path, "one.toml", method="parallel", pairs=10_000), tmp_path / "one", verbose=False)
    many = pipeline.run(cornell_config(tmp_path, "many.toml", method="parallel", pairs=7), tmp_path / "many", verbose=False)
    a, b = store(one.job_dir), store(many.job_dir)
    assert len(list((one.job_dir / "state" / "visibility").glob("*/*.done"))) == 1
    assert len(list((many.job_dir / "state" / "visibility").glob("*/*.done"))) > 10
    assert np.array_equal(visibility_rows(a), visibility_rows(b))
    assert np.array_equal(a[schema.RADIOSITY_B.name][...], b[schema.RADIOSITY_B.name][...])
    # the same scene by the walk: different lines, close radiosity (measured 2.1%, 1.3%,
    # 1.0% per channel; under 2% with the paper's face weights, which favour other directions)
    walk = pipeline.run(cornell_config(tmp_path, "walk.toml"), tmp_path / "walk", verbose=False)
    bw, bp = store(walk.job_dir)[schema.RADIOSITY_B.name][...], a[schema.RADIOSITY_B.name][...]
    assert np.abs(bp.mean(axis=0) / bw.mean(axis=0) - 1).max() < 0.03


@pytest.mark.parametrize("method", ["walk", "parallel"])
def test_kill_during_visibility_then_resume(tmp_path, method):
    cfg = cornell_config(tmp_path, radius=16, shard=256, method=method, pairs=24)
    job = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "pipeline.cli", "run", str(cfg), "--out", str(job), "--workers", "1", "--quiet"],
        cwd=ROOT, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )
    deadline = time.time() + 120
    markers = []
    while time.time() < deadline and proc.poll() is None:
        markers = list(job.glob("state/visibility/*/*.done"))
        if len(markers) >= 3:
            break
        time.sleep(0.02)
    assert proc.poll() is None, proc.stderr.read().decode()
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    time.sleep(1.0)  # let any orphan worker die (none should write after this)
    done_before = {p.name: p.read_bytes() for p in job.glob("state/visibility/*/*.done")}
    g = store(job)
    total = int(np.ceil(g[schema.VOXELS_IJK.name].shape[0] / 256)) if method == "walk" else g[schema.VISIBILITY_LINES.name].shape[0]
    assert 3 <= len(done_before) < total
    info = pipeline.status(job)
    assert info["stage"] == "visibility" and not info["running"]
    assert not (job / "store.zarr" / "radiosity").exists()

    resumed = pipeline.resume(job, verbose=False)
    assert resumed.shards_computed == total - len(done_before)
    for name, content in done_before.items():  # finished shards were not traced again
        assert next(job.glob(f"state/visibility/*/{name}")).read_bytes() == content

    clean = pipeline.run(cfg, tmp_path / "clean", verbose=False)
    assert np.array_equal(visibility_rows(store(job)), visibility_rows(store(clean.job_dir)))
    assert np.array_equal(store(job)[schema.RADIOSITY_B.name][...], store(clean.job_dir)[schema.RADIOSITY_B.name][...])
    assert pipeline.status(job)["finished"]


@pytest.mark.parametrize("method", ["walk", "parallel"])
def test_relight_reuses_visibility(tmp_path, method):
    job = tmp_path / "job"
    first = pipeline.run(cornell_config(tmp_path, method=method), job, verbose=False)
    folder = "hits" if method == "walk" else "lines"
    chunks = [p for p in (job / "store.zarr" / "visibility" / folder / "c").rglob("*") if p.is_file()]
    stamps = {p: p.stat().st_mtime_ns for p in chunks}
    if method == "walk":
        assert len(stamps) == first.voxels // 256 + (first.voxels % 256 > 0)
    b1 = store(job)[schema.RADIOSITY_B.name][...]

    blue = cornell_config(tmp_path, "relit.toml", red=(0.05, 0.065, 0.63), light=(106.8, 75.4, 25.1), method=method)
    second = pipeline.run(blue, job, verbose=False)
    assert second.visibility_reused and second.shards_computed == 0
    assert all(p.stat().st_mtime_ns == t for p, t in stamps.items())
    b2 = store(job)[schema.RADIOSITY_B.name][...]
    assert not np.allclose(b1, b2)
    assert load_config(job / "config.toml").materials["red"].reflectance == (0.05, 0.065, 0.63)

    # any geometry change (here: the voxelization) traces again
    finer = pipeline.run(cornell_config(tmp_path, "fine.toml", resolution=36, method=method), job, verbose=False)
    assert not finer.visibility_reused and finer.shards_computed > 0


def test_automatic_shards_keep_a_stores_own(tmp_path):
    # pairs_per_shard = 0 reuses a store of this geometry whatever its shards
    # (one made with an explicit count, or by another automatic rule): the
    # entries do not depend on them; an explicit other count traces again
    job = tmp_path / "job"
    first = pipeline.run(cornell_config(tmp_path, method="parallel", pairs=7), job, verbose=False)
    b1 = store(job)[schema.RADIOSITY_B.name][...]
    auto = pipeline.run(cornell_config(tmp_path, "auto.toml", method="parallel", pairs=0), job, verbose=False)
    assert first.shards_computed > 1 and auto.visibility_reused and auto.shards_computed == 0
    assert store(job)[schema.VISIBILITY_LINES.name].attrs["pairs_per_shard"] == 7
    assert np.array_equal(store(job)[schema.RADIOSITY_B.name][...], b1)
    other = pipeline.run(cornell_config(tmp_path, "other.toml", method="parallel", pairs=9), job, verbose=False)
    assert not other.visibility_reused and other.shards_computed > 0


def test_existing_scheduler_gives_the_same_answer(tmp_path):
    from distributed import LocalCluster

    cfg = cornell_config(tmp_path)
    local = pipeline.run(cfg, tmp_path / "local", verbose=False)
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=True, dashboard_address=None) as cluster:
        remote = pipeline.run(cfg, tmp_path / "remote", scheduler=cluster.scheduler_address, verbose=False)
    b = schema.RADIOSITY_B.name
    assert np.array_equal(store(local.job_dir)[b][...], store(remote.job_dir)[b][...])


def test_submit_detaches_and_status_follows(tmp_path):
    cfg = cornell_config(tmp_path)
    job = tmp_path / "job"
    t0 = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-m", "pipeline.cli", "submit", str(cfg), "--out", str(job)],
        capture_output=True, text=True, cwd=ROOT, check=True,
    )
    assert time.perf_counter() - t0 < 15
    assert str(job) in out.stdout
    deadline = time.time() + 180
    while time.time() < deadline:
        info = pipeline.status(job) if (job / "config.toml").exists() else {}
        if info.get("finished") and not info.get("running"):
            break
        time.sleep(0.5)
    assert info.get("finished"), (job / "log.txt").read_text()
    text = subprocess.run(
        [sys.executable, "-m", "pipeline.cli", "status", str(job)], capture_output=True, text=True, cwd=ROOT, check=True
    ).stdout
    assert "finished" in text and "shards" in text and "residual" in text
    assert (job / "images" / "front.exr").is_file()


@pytest.mark.parametrize("args", [["submit", "CONFIG", "--out", "JOB"], ["resume", "JOB", "--detach"]])
def test_detached_command_keeps_the_options(tmp_path, monkeypatch, args):
    # submit and resume --detach build their command line in one place: both pass --workers and --scheduler on
    from click.testing import CliRunner

    from pipeline import cli

    cfg, job = cornell_config(tmp_path), tmp_path / "job"
    job.mkdir()
    seen = []
    monkeypatch.setattr(cli, "_detach", lambda cmd, out: seen.append(cmd))
    argv = [{"CONFIG": str(cfg), "JOB": str(job)}.get(a, a) for a in args] + ["--workers", "3", "--scheduler", "tcp://x:1"]
    result = CliRunner().invoke(cli.main, argv)
    assert result.exit_code == 0, result.output
    (cmd,) = seen
    assert cmd[cmd.index("--workers") + 1] == "3" and cmd[cmd.index("--scheduler") + 1] == "tcp://x:1"
    assert cmd[3] == {"submit": "run", "resume": "resume"}[args[0]] and str(job.resolve()) in cmd


def test_kill_during_propagation_then_resume(tmp_path):
    cfg = cornell_config(tmp_path, "jacobi.toml").read_text().replace('"gauss-seidel"', '"jacobi"').replace("1e-4", "1e-9")
    path = tmp_path / "jacobi.toml"
    path.write_text(cfg)
    job = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "pipeline.cli", "run", str(path), "--out", str(job), "--quiet"],
        cwd=ROOT, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if (pipeline.status(job) if (job / "config.toml").exists() else {}).get("iteration", 0) >= 3:
            break
        time.sleep(0.01)
    assert proc.poll() is None, proc.stderr.read().decode()
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    stopped_at = pipeline.status(job)["iteration"]
    resumed = pipeline.resume(job, verbose=False)
    assert resumed.shards_computed == 0 and resumed.visibility_reused
    clean = pipeline.run(path, tmp_path / "clean", verbose=False)
    assert resumed.iterations == clean.iterations > stopped_at
    assert np.array_equal(store(job)[schema.RADIOSITY_B.name][...], store(clean.job_dir)[schema.RADIOSITY_B.name][...])


def test_local_cluster_leaves_this_process_alone():
    # numba in the driver must keep all cores for the propagation: the cluster
    # may set thread counts for its workers, never in this process's environment
    from pipeline.cluster import open_client

    names = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
    before = {k: os.environ.get(k) for k in names}
    with open_client(workers=1) as client:
        worker_env = client.run(lambda: os.environ.get("NUMBA_NUM_THREADS"))
        assert set(worker_env.values()) == {"1"}
        assert {k: os.environ.get(k) for k in names} == before


def test_workers_of_a_script_that_imports_numba_agree_with_their_environment(tmp_path):
    # A spawned worker imports the main script again, numba with it, before the
    # nanny's NUMBA_NUM_THREADS=1 is in place: unless pipeline.worker_setup reads
    # numba's config again, the first kernel a worker compiles from a cold cache stops
    # its task ("Cannot set NUMBA_NUM_THREADS ...", as from a user script calling
    # pipeline.run).  What that error compares: the config and the environment.
    script = tmp_path / "probe.py"
    script.write_text(
        "import workers.lines  # numba at the top level\n"
        "def info():\n"
        "    import os, numba\n"
        "    return os.environ.get('NUMBA_NUM_THREADS'), numba.config.NUMBA_NUM_THREADS\n"
        "if __name__ == '__main__':\n"
        "    from pipeline.cluster import open_client\n"
        "    with open_client(workers=1) as client:\n"
        "        print(list(client.run(info).values()))\n"
    )
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[('1', 1)]"


def test_propagation_memory_grows_with_n_not_with_the_store(tmp_path):
    import tracemalloc

    job = tmp_path / "job"
    first = pipeline.run(cornell_config(tmp_path, radius=12, chunk=128, shard=1024), job, verbose=False)
    raw = store(job)[schema.VISIBILITY_HITS.name].nbytes  # N * W * 4 bytes
    relit = cornell_config(tmp_path, "relit.toml", radius=12, chunk=128, shard=1024, light=(10.0, 10.0, 10.0))
    tracemalloc.start()
    second = pipeline.run(relit, job, verbose=False)  # visibility reused: propagation and render only
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert second.visibility_reused and second.iterations >= 3
    # the driver never holds the visibility array: a few chunks plus the O(N) state
    print(f"propagation+render peak {peak / 1e6:.1f} MB traced, visibility store {raw / 1e6:.1f} MB raw")
    assert peak < 0.35 * raw, (peak, raw)
    assert raw > 5 * first.voxels * 3 * 8  # the check means something: N*|S_R| >> N


def test_anderson_mixing_resumes_exactly(tmp_path):
    # a job stopped after a few sweeps (the checkpoint is all a kill leaves)
    # and run again continues the mixing where it was: the same B, bit for
    # bit, as a job never stopped, and within the tolerance of the extrapolated one
    text = cornell_config(tmp_path, "aa.toml").read_text().replace('"gauss-seidel"', '"jacobi"')
    text = text.replace("[propagation]", "[propagation]\nanderson = 3")
    assert "anderson = 3" in text
    path = tmp_path / "aa.toml"
    path.write_text(text)
    stopped = tmp_path / "stopped"
    short = tmp_path / "short.toml"
    short.write_text(text.replace("max_iterations = 100", "max_iterations = 3"))
    first = pipeline.run(short, stopped, verbose=False)
    assert first.iterations == 3 and not first.converged
    resumed = pipeline.run(path, stopped, verbose=False)
    clean = pipeline.run(path, tmp_path / "clean", verbose=False)
    assert resumed.converged and resumed.iterations == clean.iterations > 3
    assert np.array_equal(store(stopped)[schema.RADIOSITY_B.name][...], store(clean.job_dir)[schema.RADIOSITY_B.name][...])
    plain = pipeline.run(cornell_config(tmp_path, "plain.toml"), tmp_path / "plain", verbose=False)
    b_aa = store(clean.job_dir)[schema.RADIOSITY_B.name][...].astype(np.float64)
    b_plain = store(plain.job_dir)[schema.RADIOSITY_B.name][...].astype(np.float64)
    assert np.abs(b_aa - b_plain).max() / b_plain.max() < 2e-4
