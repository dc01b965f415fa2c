"""Scratch files for PyBullet: gone after a load, and a SIGKILLed process's swept later."""

import os
import signal
import subprocess
import sys
import time

import pytest

from pipeline.sim import scratch


@pytest.fixture()
def root(tmp_path, monkeypatch):
    monkeypatch.setattr(scratch, "_root", lambda: tmp_path)
    return tmp_path


def _dead_pid() -> int:
    out = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                         capture_output=True, text=True, check=True)
    return int(out.stdout)


def _aged(path, seconds):
    t = time.time() - seconds
    for p in [*path.iterdir(), path]:
        os.utime(p, (t, t))


def test_sweep_removes_only_dead_and_stale_folders(root):
    dead_old = root / str(_dead_pid())
    dead_old.mkdir()
    (dead_old / "robot_x.urdf").write_text("x")
    _aged(dead_old, scratch.STALE_S + 5)
    dead_fresh = root / str(_dead_pid())
    dead_fresh.mkdir()
    (dead_fresh / "hulls_x.obj").write_text("x")  # could be a process of another PID namespace
    live = root / str(os.getppid())
    live.mkdir()
    (live / "robot_y.urdf").write_text("y")
    _aged(live, scratch.STALE_S + 5)
    other = root / "notes"
    other.mkdir()
    _aged(other, scratch.STALE_S + 5)

    assert scratch.sweep() == [dead_old]
    assert not dead_old.exists()
    assert (dead_fresh / "hulls_x.obj").exists() and (live / "robot_y.urdf").exists() and other.exists()


def test_scratch_file_is_unlinked_after_use_and_on_error(root):
    with scratch.scratch_file(".urdf", "robot_") as path:
        assert os.path.dirname(path) == str(root / str(os.getpid()))
        assert os.path.exists(path)
    assert not os.path.exists(path)
    with pytest.raises(RuntimeError), scratch.scratch_file(".obj", "hulls_") as path:
        raise RuntimeError("load failed")
    assert not os.path.exists(path)
    assert list((root / str(os.getpid())).iterdir()) == []


def test_a_sigkilled_loader_leaves_a_file_that_a_later_process_sweeps(root):
    code = (
        "import sys, time\n"
        "from pathlib import Path\n"
        "from pipeline.sim import scratch\n"
        f"scratch._root = lambda: Path({str(root)!r})\n"
        "with scratch.scratch_file('.urdf', 'robot_') as path:\n"
        "    print(path, flush=True)\n"
        "    time.sleep(60)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    path = proc.stdout.readline().strip()
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    proc.stdout.close()
    assert os.path.exists(path)  # the finally did not run

    folder = root / str(proc.pid)
    assert scratch.sweep() == []  # too fresh yet
    assert scratch.sweep(now=time.time() + scratch.STALE_S + 1) == [folder]
    assert not folder.exists()


def test_loading_the_robot_leaves_no_scratch_file(root):
    import pybullet as pb

    from pipeline.sim.robot import load_robot

    client = pb.connect(pb.DIRECT)
    try:
        handles = load_robot(client)
    finally:
        pb.disconnect(client)
    assert len(handles.arm_joints) == 7
    assert list((root / str(os.getpid())).iterdir()) == []
