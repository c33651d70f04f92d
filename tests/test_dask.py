"""Sweeps on a real Dask cluster on loopback: a `dask scheduler` and two `dask worker`
processes. The distributed result equals the local one bit for bit, also when a worker
is killed partway; an unreachable scheduler is a one-line error with exit code 2.
Every process is bounded in time and stopped by the test."""

import contextlib
import io
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

distributed = pytest.importorskip("distributed", reason="needs the extra: pip install thrusttrack[dask]")

from thrusttrack.cli import main  # noqa: E402

BIN = os.path.dirname(sys.executable)
N, CHUNK = 2000, 250
ARGS = ["sweep", "quadrotor-hover", "--n", str(N), "--chunk", str(CHUNK), "--seed", "11", "--quiet",
        "--set", "simulation.t_final=2"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(cond, timeout, what):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def cluster(tmp_path):
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, THRUSTTRACK_CACHE_DIR=str(tmp_path / "cache"))
    log = open(tmp_path / "dask.log", "wb")
    procs = [subprocess.Popen([os.path.join(BIN, "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], env=env, stdout=log, stderr=log)]
    try:
        client = None
        end = time.monotonic() + 60
        while client is None and time.monotonic() < end:
            try:
                client = distributed.Client(addr, timeout="2s")
            except OSError:
                time.sleep(0.2)
        assert client is not None, "the scheduler did not come up"
        for i in range(2):
            procs.append(subprocess.Popen([os.path.join(BIN, "dask"), "worker", addr, "--nthreads", "1", "--no-nanny",
                                           "--no-dashboard", "--name", f"w{i}", "--memory-limit", "0"],
                                          env=env, stdout=log, stderr=log))
        _wait_for(lambda: len(client.scheduler_info()["workers"]) == 2, 60, "two workers")
        client.close()
        yield addr, procs, env
    finally:
        for p in procs[::-1]:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=10)
        log.close()


def _run(argv):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(argv)
    return code, err.getvalue()


def _same(a_dir, b_dir):
    a, b = np.load(a_dir / "results.npz"), np.load(b_dir / "results.npz")
    assert set(a.files) == set(b.files)
    for k in a.files:
        assert np.array_equal(a[k], b[k], equal_nan=True), k


@pytest.fixture(scope="module")
def local_result(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "s"
    code, err = _run(ARGS + ["--out", str(out)])
    assert code == 0, err
    return out


def test_distributed_equals_local(cluster, local_result, tmp_path):
    addr, procs, env = cluster
    out = tmp_path / "d"
    code, err = _run(ARGS + ["--out", str(out), "--scheduler", addr])
    assert code == 0, err
    _same(local_result, out)
    assert len(list((out / "chunks").glob("chunk_*.npz"))) == N // CHUNK


def test_worker_killed_partway(cluster, local_result, tmp_path):
    addr, procs, env = cluster
    out = tmp_path / "k"
    cmd = [sys.executable, "-m", "thrusttrack", *ARGS, "--out", str(out), "--scheduler", addr]
    sweep = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        _wait_for(lambda: (out / "chunks").exists() and len(list((out / "chunks").glob("chunk_*.npz"))) >= 1
                  or sweep.poll() is not None, 240, "the first chunk")
        assert sweep.poll() is None, "the sweep ended before a worker could be killed"
        os.kill(procs[1].pid, signal.SIGKILL)  # one worker dies mid-sweep
        sweep.wait(timeout=300)
    finally:
        if sweep.poll() is None:
            sweep.kill()
            sweep.wait(timeout=30)
    assert sweep.returncode == 0, sweep.stderr.read().decode()[-800:]
    assert procs[1].poll() is not None  # it really died
    _same(local_result, out)


def test_unreachable_scheduler_is_a_clear_error(tmp_path):
    addr = f"tcp://127.0.0.1:{_free_port()}"  # nothing listens there
    out = tmp_path / "u"
    code, err = _run(ARGS + ["--out", str(out), "--scheduler", addr])
    assert code == 2
    assert addr in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not out.exists()  # nothing written
