"""The figures drawn in a process of their own (figure_process.py): the same PNGs as
``SimResult.plot``, its errors raised here by type, a process that dies is a named
error, and an error while it draws leaves nothing on disk."""

from __future__ import annotations

import os
import warnings

import numpy as np
import pytest

import thrusttrack as tt
from thrusttrack import cli, figure_process
from thrusttrack.figure_process import FigureProcess, FigureProcessError


def synthetic_result(n=400, u0=4.9):
    """A SimResult from synthetic records (no simulation), with limits so every panel draws."""
    t = np.linspace(0.0, 8.0, n)
    decay = np.exp(-2.0 * t)
    p_d = np.stack([np.cos(t), np.sin(t), 0.2 * t], axis=1)
    p = p_d + 0.5 * decay[:, None]
    p[-1] = p_d[-1]  # an exact zero error: the log axis raises it to the floor, and says so
    v = np.gradient(p, t, axis=0)
    torque = 0.01 * np.stack([decay, -decay, 0.5 * decay], axis=1)
    recs = dict(t=t, p=p, v=v, R=np.broadcast_to(np.eye(3), (n, 3, 3)).copy(), w=np.zeros((n, 3)),
                u=u0 + decay, u_dot=-2.0 * decay, thrust=u0 + decay, torque=torque, torque_cmd=torque,
                thrust_ddot=4.0 * decay, V=decay ** 2, W=-4.0 * decay ** 2, heading_error=np.zeros(n),
                V_heading=np.zeros(n), p_d=p_d, v_d=np.gradient(p_d, t, axis=0), delta=np.zeros((n, 3)),
                delta_w=np.zeros((n, 3)))
    return tt.SimResult.from_records(recs, alive=True, t_fail=float("nan"), dt=0.02,
                                     meta={"thrust_axis": [0.0, 0.0, 1.0]})


def test_the_process_draws_the_same_pngs_as_plot(tmp_path):
    import matplotlib.pyplot as plt

    res = synthetic_result()
    for f in res.plot(tmp_path / "here", title="same").values():
        plt.close(f)
    with FigureProcess() as figures:
        figures.draw(res, str(tmp_path / "there"), "same")
        figures.wait()
        # a second request is served too (with another title: other pixels)
        figures.draw(res, str(tmp_path / "again"), "other")
        figures.wait()
    for name in ("path3d.png", "histories.png"):
        here, there = (tmp_path / "here" / name).read_bytes(), (tmp_path / "there" / name).read_bytes()
        assert len(here) > 10_000 and here == there, name
        assert (tmp_path / "again" / name).read_bytes() != here


def test_an_oserror_in_the_process_is_raised_here_as_such(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    with FigureProcess() as figures:
        figures.draw(synthetic_result(), str(blocker / "sub"), None)
        with pytest.raises(OSError) as exc:
            figures.wait()
        assert str(blocker) in str(exc.value)
        figures.draw(synthetic_result(), str(tmp_path / "ok"), None)  # it still serves
        figures.wait()
    assert sorted(os.listdir(tmp_path / "ok")) == ["histories.png", "path3d.png"]


def test_a_process_that_died_is_a_named_error(tmp_path):
    figures = FigureProcess()
    try:
        figures._proc.kill()
        figures._proc.wait()
        with pytest.raises(FigureProcessError, match="exit code"):
            figures.draw(synthetic_result(), str(tmp_path), None)
            figures.wait()
    finally:
        figures.close()
    assert os.listdir(tmp_path) == []


def test_an_error_while_it_draws_leaves_nothing_and_ends_it(tmp_path):
    figures = FigureProcess()
    try:
        with pytest.raises(TypeError):  # summary.json cannot be written: after draw() was asked
            cli._write_outputs(str(tmp_path / "out"), "x = 1\n", synthetic_result(), {"bad": object()}, "t",
                               figures)
        assert figures._proc.poll() is not None   # killed before the temporary folder was removed
    finally:
        figures.close()
    assert os.listdir(tmp_path) == []


def test_outputs_with_the_process_and_without_it_are_the_same(tmp_path, monkeypatch):
    res = synthetic_result()
    summary = {"status": "OK", "x": 1.5}
    with FigureProcess() as figures:
        cli._write_outputs(str(tmp_path / "a"), "x = 1\n", res, summary, "t", figures)

    def refuse(*args, **kw):
        raise OSError(24, "Too many open files")

    monkeypatch.setattr(figure_process.subprocess, "Popen", refuse)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert cli._figure_process() is None   # said, not silent
    assert any("drawing them after the run" in str(w.message) for w in caught)
    cli._write_outputs(str(tmp_path / "b"), "x = 1\n", res, summary, "t", None)
    names = sorted(cli.OUTPUT_FILES)
    assert sorted(os.listdir(tmp_path / "a")) == sorted(os.listdir(tmp_path / "b")) == names
    for name in names:
        if name.endswith(".npz"):  # a zip: its entries carry the time they were written
            a, b = np.load(tmp_path / "a" / name), np.load(tmp_path / "b" / name)
            assert sorted(a) == sorted(b) and all(np.array_equal(a[k], b[k]) for k in a)
        else:
            assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name


@pytest.mark.skipif(not hasattr(os, "getpgid"), reason="POSIX process groups")
def test_it_leaves_ctrl_c_to_the_parent_and_ends_with_its_input(tmp_path):
    import subprocess

    figures = FigureProcess()
    try:
        proc = figures._proc
        # a terminal's Ctrl-C goes to its foreground process group: not to the figure process
        assert os.getpgid(proc.pid) != os.getpgid(0)
        figures.draw(synthetic_result(), str(tmp_path / "a"), None)
        figures.wait()
        assert sorted(os.listdir(tmp_path / "a")) == ["histories.png", "path3d.png"]
        proc.stdin.close()                # the parent ended (os._exit on Ctrl-C): its input closes
        assert proc.wait(timeout=60) == 0
    except subprocess.TimeoutExpired:
        pytest.fail("the figure process did not end when its input closed")
    finally:
        figures.close()
