"""A user's errors end in one line naming the file, key or path, with exit status 2 and no traceback.

The fast tests call the functions and the CLI in-process (click's runner);
the slow ones run ``radiosity`` in subprocesses, as a user does, and start
clusters or fill a disk.
"""

import errno
import json
import logging
import os
import re
import shutil
import socket
import subprocess
import sys
import time
import types
import warnings
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import pipeline
from pipeline import cli
from pipeline.cluster import check_workers, completed, connect, parse_scheduler, security_for
from pipeline.config import ConfigError, load_config
from pipeline.errors import DiskFullError, UserError, disk_full, user_message
from pipeline.job import _prepare_job_dir, _warn_if_dark
from pipeline.scene import load_scene

ROOT = Path(__file__).resolve().parents[1]


def triangle_config(tmp_path, vertices="v 0 0 0\nv 1 0 0\nv 0 1 0\n", faces="f 1 2 3\n", extra="", name=""):
    """A config of one triangle mesh (``tmp_path / NAME mesh.obj``), lit, at resolution 8."""
    mesh = tmp_path / f"{name}mesh.obj"
    mesh.write_text(vertices + faces)
    path = tmp_path / f"{name}job.toml"
    path.write_text(f'[[objects]]\nmesh = "{mesh}"\nmaterial = "m"\n[materials.m]\nreflectance = [0.5, 0.5, 0.5]\n'
                    f"exitance = [1.0, 1.0, 1.0]\n[voxelization]\nresolution = 8\n{extra}")
    return path


def run_cli(*args, env=None):
    """``radiosity ARGS`` in-process: (exit status, stderr)."""
    result = CliRunner().invoke(cli.main, list(map(str, args)), env=env)
    return result.exit_code, result.stderr


def assert_one_line(status, stderr, *fragments, code=2):
    lines = stderr.strip().splitlines()
    assert status == code, stderr
    assert len(lines) == 1 and lines[0].startswith("radiosity: ") and "Traceback" not in stderr, stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


# ----------------------------------------------------------------------------
# fast: functions and the CLI in-process


def test_config_error_is_a_user_error():
    assert issubclass(ConfigError, UserError) and issubclass(ConfigError, ValueError)
    assert user_message(ConfigError("a.toml: [x] y: bad")) == "a.toml: [x] y: bad"
    assert user_message(OSError(errno.EROFS, "Read-only file system", "/x/y")) == "/x/y: Read-only file system"
    assert user_message(KeyError("bug")) is None and user_message(OSError(errno.EIO, "I/O error")) is None


def test_config_not_utf8_names_the_file(tmp_path):
    path = triangle_config(tmp_path)
    path.write_bytes(b"# caf\xe9\n" + path.read_bytes())
    with pytest.raises(ConfigError, match=r"job\.toml: not UTF-8 text \(byte 5 is 0xe9\)"):
        load_config(path)
    assert_one_line(*run_cli("run", path, "--out", tmp_path / "job"), str(path), "not UTF-8")
    assert not (tmp_path / "job").exists()


def test_debug_shows_the_traceback(tmp_path):
    path = triangle_config(tmp_path)
    path.write_bytes(b"\xff" + path.read_bytes())
    for args, env in ((["--debug"], None), ([], {"RADIOSITY_DEBUG": "1"})):
        status, stderr = run_cli(*args, "run", path, "--out", tmp_path / "job", env=env)
        assert status == 2 and "Traceback" in stderr and stderr.strip().splitlines()[-1].startswith("radiosity: ")


def test_version():
    result = CliRunner().invoke(cli.main, ["--version"])
    assert result.exit_code == 0 and result.output.startswith("radiosity ")


def test_nan_vertex_is_named(tmp_path):
    path = triangle_config(tmp_path, "v 0 0 0\nv 1 0 0\nv 0 1 0\nv nan 0 1\n", "f 1 2 3\nf 2 3 4\n")
    with pytest.raises(ConfigError, match=r"mesh\.obj: vertex 3 \(counting from 0\) has a NaN coordinate \[nan, 0\.0, 1\.0\]"):
        load_scene(load_config(path))
    path = triangle_config(tmp_path, "v 0 0 0\nv inf 0 0\nv 0 1 0\n")
    with pytest.raises(ConfigError, match=r"vertex 1 \(counting from 0\) has a infinite coordinate"):
        load_scene(load_config(path))


def test_coincident_and_degenerate_meshes(tmp_path):
    path = triangle_config(tmp_path, "v 1 1 1\nv 1 1 1\nv 1 1 1\n")
    with pytest.raises(ConfigError, match=r"mesh\.obj: all 3 triangle corners coincide at \[1\.0, 1\.0, 1\.0\]"):
        load_scene(load_config(path))
    path = triangle_config(tmp_path, "v 0 0 0\nv 1 0 0\nv 2 0 0\n")
    with pytest.raises(ConfigError, match=r"mesh\.obj: every triangle is degenerate"):
        load_scene(load_config(path))


def test_a_bad_mesh_is_refused_before_anything_is_written(tmp_path):
    path = triangle_config(tmp_path, "v 1 1 1\nv 1 1 1\nv 1 1 1\n")
    status, stderr = run_cli("run", path, "--out", tmp_path / "job")
    assert_one_line(status, stderr, "mesh.obj: all 3 triangle corners coincide")
    assert not (tmp_path / "job").exists()


def test_a_failed_run_is_recorded_and_shown_by_status(tmp_path, monkeypatch):
    # a failure once the job has started (here in the voxelize stage) is
    # recorded, so that `status` of a detached job shows it
    from pipeline.errors import UserError as Failure

    def fail(*args, **kwargs):
        raise Failure("mesh.obj: the voxelization failed here")

    monkeypatch.setattr("pipeline.job.voxelize_stage", fail)
    status, stderr = run_cli("run", triangle_config(tmp_path), "--out", tmp_path / "job")
    assert_one_line(status, stderr, "the voxelization failed here")
    info = json.loads((tmp_path / "job" / "state" / "status.json").read_text())
    assert info["failed"] and "the voxelization failed here" in info["error"]
    result = CliRunner().invoke(cli.main, ["status", str(tmp_path / "job")])
    assert "state      failed; after fixing it: radiosity resume" in result.output
    assert "error      " in result.output and "the voxelization failed here" in result.output
    assert "interrupted or not started" not in result.output


def test_job_dir_under_a_file(tmp_path):
    (tmp_path / "file").write_text("")
    with pytest.raises(UserError, match=r"file/job: cannot use as the job directory: a component of the path is a regular file"):
        _prepare_job_dir(tmp_path / "file" / "job")
    assert_one_line(*run_cli("run", triangle_config(tmp_path), "--out", tmp_path / "file" / "job"),
                    "file/job: cannot use as the job directory")


@pytest.mark.parametrize("code, words", [(errno.EROFS, "on a read-only file system"),
                                          (errno.EACCES, "not writable (permission denied)")])
def test_job_dir_not_writable(tmp_path, monkeypatch, code, words):
    # chmod does not stop root, and a read-only mount needs privileges: the
    # error the kernel would raise is raised at the first write instead (the
    # slow tier does both for real)
    def refuse(*args, **kwargs):
        raise OSError(code, os.strerror(code), str(tmp_path / "job" / "state"))

    monkeypatch.setattr("pipeline.job.tempfile.mkstemp", refuse)
    with pytest.raises(UserError, match=re.escape(f"job: cannot use as the job directory: {words}")):
        _prepare_job_dir(tmp_path / "job")


def test_disk_full_message(tmp_path):
    (tmp_path / "store.bin").write_bytes(b"x" * 2000)
    err = disk_full(OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "store.bin")), tmp_path, 5_000_000)
    assert isinstance(err, DiskFullError) and isinstance(err, UserError)
    text = str(err)
    assert text.startswith(f"{tmp_path / 'store.bin'}: disk full; ") and "free on" in text
    assert "2.0 kB written so far" in text and "needs up to 5.0 MB" in text
    assert text.endswith(f"`radiosity resume {tmp_path}` continues") and "\n" not in text


def test_workers_below_one_refused(tmp_path):
    path = triangle_config(tmp_path)
    for n in (-1, 0):
        assert_one_line(*run_cli("run", path, "--out", tmp_path / "job", "--workers", n), f"--workers: must be >= 1, got {n}")
    assert_one_line(*run_cli("submit", path, "--out", tmp_path / "job", "--workers", -1), "--workers")
    with pytest.raises(UserError, match="workers: must be an integer >= 1, got -1"):
        pipeline.run(path, tmp_path / "job", workers=-1)
    with pytest.raises(UserError):
        check_workers(-3)
    assert not (tmp_path / "job").exists()
    with pytest.raises(ConfigError, match=r"\[cluster\] workers: must be >= 0, got -1"):
        load_config(triangle_config(tmp_path, extra="[cluster]\nworkers = -1\n"))


@pytest.mark.parametrize("address, words", [
    ("nonsense", "scheduler address 'nonsense': missing port number"),
    ("foo://host:1", "unknown scheme 'foo'"),
    ("tcp://127.0.0.1:99999", "needs a host and a port in 1..65535"),
])
def test_bad_scheduler_address(address, words):
    with pytest.raises(UserError, match=words.replace("(", r"\(").replace(".", r"\.")):
        parse_scheduler(address)


def test_unreachable_scheduler_fails_fast_naming_it():
    with socket.socket() as s:  # a port with nobody listening
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(UserError, match=f"cannot connect to the dask scheduler at tcp://127.0.0.1:{port} within 0.3 s"):
        connect(f"tcp://127.0.0.1:{port}", timeout=0.3)
    with pytest.raises(UserError, match="a tls:// scheduler needs"):
        connect("tls://127.0.0.1:1", timeout=0.3)


def test_bad_scheduler_fails_before_voxelizing(tmp_path):
    status, stderr = run_cli("run", triangle_config(tmp_path), "--out", tmp_path / "job", "--scheduler", "nonsense")
    assert_one_line(status, stderr, "scheduler address 'nonsense'")
    assert not (tmp_path / "job" / "store.zarr").exists()  # nothing voxelized
    assert json.loads((tmp_path / "job" / "state" / "status.json").read_text())["failed"]


def test_tls_keys(tmp_path):
    assert security_for() is None
    for name in ("ca.pem", "cert.pem"):
        (tmp_path / name).write_text("not a certificate\n")
    config = load_config(triangle_config(tmp_path, extra='[cluster]\ntls_ca_file = "ca.pem"\ntls_cert = "cert.pem"\n'))
    assert config.cluster.tls_ca_file == (tmp_path / "ca.pem").resolve() and config.cluster.tls_key is None
    with pytest.raises(UserError, match=r"\[cluster\] tls_ca_file / tls_cert / tls_key \(.*ca\.pem.*\): cannot load"):
        security_for(config.cluster.tls_ca_file, config.cluster.tls_cert)
    with pytest.raises(ConfigError, match=r"\[cluster\] tls_key: file not found: .*missing\.pem"):
        load_config(triangle_config(tmp_path, extra='[cluster]\ntls_key = "missing.pem"\n'))


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command to make a certificate")
def test_tls_scheduler_is_reached_with_the_config_keys(tmp_path):
    from distributed import LocalCluster
    from distributed.security import Security

    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", tmp_path / "key.pem",
                    "-out", tmp_path / "cert.pem", "-days", "2", "-subj", "/CN=127.0.0.1"], check=True, capture_output=True)
    ca, cert, key = (str(tmp_path / n) for n in ("cert.pem", "cert.pem", "key.pem"))
    server = Security(tls_ca_file=ca, tls_scheduler_cert=cert, tls_scheduler_key=key, tls_client_cert=cert,
                      tls_client_key=key, require_encryption=True)
    with LocalCluster(n_workers=0, processes=False, protocol="tls://", security=server, dashboard_address=None,
                      scheduler_kwargs={"dashboard_address": ":0"}, host="127.0.0.1") as cluster:
        client = connect(cluster.scheduler_address, timeout=3, security=security_for(ca, cert, key))
        try:
            assert client.scheduler_info()["address"] == cluster.scheduler_address
        finally:
            client.close()


def test_no_workers_warns_then_fails_with_a_resume_hint():
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=0, processes=False, dashboard_address=None,
                      scheduler_kwargs={"dashboard_address": ":0"}) as cluster, Client(cluster) as client:
        future = client.submit(sum, [1, 2], pure=False)
        with pytest.warns(UserWarning, match=f"no workers connected to {cluster.scheduler_address}"):
            with pytest.raises(UserError, match=r"no workers connected to .* for 0.3 s \(\[cluster\] worker_wait\); "
                                                r"1 shards not traced; start workers, then radiosity resume J"):
                list(completed(client, [future], worker_wait=0.3, poll=0.1, resume_hint="radiosity resume J"))


def test_no_emitter_and_black_background_warns(tmp_path):
    config = load_config(triangle_config(tmp_path))
    vox = types.SimpleNamespace(exitance=np.zeros((1, 3)), material=np.zeros(4, np.int32), emission_weight=np.ones(4))
    with pytest.warns(UserWarning, match="nothing emits light .* B is 0 everywhere"):
        _warn_if_dark(config, vox)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _warn_if_dark(config, types.SimpleNamespace(exitance=np.ones((1, 3)), material=vox.material,
                                                    emission_weight=vox.emission_weight))
        _warn_if_dark(config.replace(scene=config.scene.__class__(background=(0.1, 0.1, 0.1))), vox)


def test_worker_logs_that_repeat_the_drivers_line_are_dropped(monkeypatch):
    from pipeline import worker_setup

    monkeypatch.delenv("RADIOSITY_DEBUG", raising=False)
    logger = logging.getLogger("distributed.worker")
    before = list(logger.filters)
    try:
        worker_setup.quiet_worker_logs()
        worker_setup.quiet_worker_logs()
        added = [f for f in logger.filters if f not in before]
        assert len(added) == 1
        record = lambda msg: logging.LogRecord("distributed.worker", logging.ERROR, __file__, 1, msg, None, None)
        assert not added[0].filter(record("Compute Failed\nKey: x"))
        assert not added[0].filter(record("Failed to communicate with scheduler during heartbeat."))
        assert added[0].filter(record("something else"))
    finally:
        logger.filters[:] = before


# ----------------------------------------------------------------------------
# slow: the CLI in subprocesses, clusters, real file systems


def radiosity(*args, env=None, timeout=300):
    """``python -m pipeline.cli ARGS`` in a subprocess: (exit status, stderr)."""
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, env={**os.environ, **(env or {})}, timeout=timeout)
    return proc.returncode, proc.stderr


@pytest.mark.slow
def test_cli_bad_inputs_in_subprocesses(tmp_path):
    cases = []
    path = triangle_config(tmp_path, name="latin1-")
    path.write_bytes(b"# caf\xe9\n" + path.read_bytes())
    cases.append((("run", path, "--out", tmp_path / "j1"), "not UTF-8"))
    nan = triangle_config(tmp_path, "v 0 0 0\nv nan 0 0\nv 0 1 0\n", name="nan-")
    cases.append((("run", nan, "--out", tmp_path / "j2"), "vertex 1 (counting from 0) has a NaN coordinate"))
    # (the other cases run in-process in the fast tier, through the same code)
    cases.append((("run", triangle_config(tmp_path), "--out", tmp_path / "j4", "--scheduler", "tcp://127.0.0.1:1"),
                  "cannot connect to the dask scheduler at tcp://127.0.0.1:1"))
    for args, words in cases:
        assert_one_line(*radiosity(*args), words)


def _mount_tmpfs(where: Path, options: str) -> bool:
    where.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0 or shutil.which("mount") is None:
        return False
    return subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)], capture_output=True).returncode == 0


@pytest.mark.slow
def test_job_dir_on_a_read_only_file_system(tmp_path):
    ro = tmp_path / "ro"
    if not _mount_tmpfs(ro, "ro,size=1m"):
        pytest.skip("mounting a tmpfs needs root")
    try:
        assert_one_line(*radiosity("run", triangle_config(tmp_path), "--out", ro / "job"),
                        f"{ro / 'job'}: cannot use as the job directory: on a read-only file system")
    finally:
        subprocess.run(["umount", str(ro)], check=True)


@pytest.mark.slow
def test_job_dir_not_writable_for_real(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    prefix = []
    if os.geteuid() == 0:
        # root ignores the mode: run as an unprivileged user of a user namespace (its files stay root's)
        if not shutil.which("unshare") or subprocess.run(["unshare", "-U", "--map-user=1000", "true"]).returncode:
            pytest.skip("as root, needs unshare to drop the privilege to write anywhere")
        prefix = ["unshare", "-U", "--map-user=1000", "--map-group=1000"]
    try:
        proc = subprocess.run([*prefix, sys.executable, "-m", "pipeline.cli", "run", str(triangle_config(tmp_path)),
                               "--out", str(locked / "job")], capture_output=True, text=True, cwd=ROOT, timeout=120)
        assert_one_line(proc.returncode, proc.stderr, f"{locked / 'job'}: cannot use as the job directory: not writable")
    finally:
        locked.chmod(0o755)


DISK_FULL_DRIVER = """
import errno, os, sys
import pipeline.stores as stores

def full(job, *args, **kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(job.state / "checkpoint-000001.npz"))

stores.save_checkpoint = full  # the first sweep's checkpoint meets a full disk
from pipeline.cli import main
main(sys.argv[1:], prog_name="radiosity")
"""


def light_over_floor(tmp_path, resolution=12, radius=4):
    """A config: a light over a floor, small enough to run in seconds."""
    from reference.scenes import quad

    light = quad(tmp_path / "light.obj", [[-1, 2, -1], [1, 2, -1], [1, 2, 1], [-1, 2, 1]])
    floor = quad(tmp_path / "floor.obj", [[-4, 0, -4], [-4, 0, 4], [4, 0, 4], [4, 0, -4]])
    path = tmp_path / "job.toml"
    path.write_text(f'[[objects]]\nmesh = "{light}"\nmaterial = "light"\n[[objects]]\nmesh = "{floor}"\n'
                    'material = "floor"\n[materials.light]\nreflectance = [0.0, 0.0, 0.0]\nexitance = [10.0, 10.0, 10.0]\n'
                    f"[materials.floor]\nreflectance = [0.5, 0.5, 0.5]\n[voxelization]\nresolution = {resolution}\n"
                    f"[visibility]\nradius = {radius}\nshard_voxels = 256\nchunk_voxels = 256\n[cluster]\nworkers = 1\n")
    return path


@pytest.mark.slow
def test_disk_full_on_a_tiny_file_system_then_resume(tmp_path):
    # a real full disk: a tmpfs of 64 kB, met by the voxelization or a worker's chunks
    disk = tmp_path / "disk"
    if not _mount_tmpfs(disk, "size=64k"):
        pytest.skip("mounting a tmpfs needs root")
    try:
        path, job = light_over_floor(tmp_path, resolution=24, radius=6), disk / "job"
        # --force: the size check would refuse the job for the disk before it starts
        status, stderr = radiosity("run", path, "--out", job, "--quiet", "--force")
        assert_one_line(status, stderr, ": disk full; ", "free on", f"`radiosity resume {job}` continues")
        subprocess.run(["mount", "-o", "remount,size=64m", str(disk)], check=True)
        status, stderr = radiosity("resume", job)
        assert status == 0, stderr
        assert json.loads((job / "state" / "status.json").read_text())["finished"]
    finally:
        subprocess.run(["umount", str(disk)], check=True)


@pytest.mark.slow
def test_disk_full_then_resume(tmp_path):
    # a full disk met in the driver (the propagation's checkpoint): simulated, as it runs anywhere
    path, job = light_over_floor(tmp_path), tmp_path / "job"
    proc = subprocess.run([sys.executable, "-c", DISK_FULL_DRIVER, "run", str(path), "--out", str(job), "--quiet"],
                          capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert_one_line(proc.returncode, proc.stderr, "checkpoint-000001.npz: disk full", "free on",
                    "the visibility store needs up to", f"`radiosity resume {job}` continues")
    assert json.loads((job / "state" / "status.json").read_text())["failed"]
    status, stderr = radiosity("resume", job)
    assert status == 0, stderr
    info = json.loads((job / "state" / "status.json").read_text())
    assert info["finished"] and not info["failed"] and info["error"] is None


@pytest.mark.slow
def test_external_scheduler_without_workers_fails_after_worker_wait(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    sched = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port",
                              str(port), "--no-dashboard"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        address = f"tcp://127.0.0.1:{port}"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.2)
        path = triangle_config(tmp_path, extra="[cluster]\nworker_wait = 1\n")
        status, stderr = radiosity("run", path, "--out", tmp_path / "job", "--scheduler", address)
        lines = stderr.strip().splitlines()
        assert status == 2 and "Traceback" not in stderr, stderr
        assert lines[0].startswith(f"radiosity: warning: no workers connected to {address}")
        assert lines[-1] == (f"radiosity: no workers connected to {address} for 1 s ([cluster] worker_wait); "
                             f"1 shards not traced; start workers, then radiosity resume {tmp_path / 'job'}")
        # a detached run that fails the same way shows as failed, with the line
        subprocess.run([sys.executable, "-m", "pipeline.cli", "submit", str(path), "--out", str(tmp_path / "job2"),
                        "--scheduler", address], check=True, capture_output=True, cwd=ROOT)
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            info = json.loads((tmp_path / "job2" / "state" / "status.json").read_text()) if (
                tmp_path / "job2" / "state" / "status.json").is_file() else {}
            if info.get("failed"):
                break
            time.sleep(0.5)
        out = subprocess.run([sys.executable, "-m", "pipeline.cli", "status", str(tmp_path / "job2")],
                             capture_output=True, text=True, cwd=ROOT).stdout
        assert "state      failed" in out and "no workers connected to" in out, out
    finally:
        sched.terminate()
        sched.wait(30)


@pytest.mark.slow
def test_local_cluster_takes_any_free_http_port():
    from pipeline.cluster import local_cluster

    with socket.socket() as s:
        try:
            s.bind(("0.0.0.0", 8787))
        except OSError:
            pass  # already taken by someone else: the case in point
        s.listen()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            with local_cluster(1):
                pass
    assert not [w for w in caught if "already in use" in str(w.message)]
