"""Fixtures: an embedded FMGRASP_HOME, and a private redis-server with a real worker."""

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

FMGRASP = str(Path(sys.executable).with_name("fmgrasp"))


@pytest.fixture
def home(tmp_path, monkeypatch):
    """An empty FMGRASP_HOME and the embedded (eager) mode, for one test."""
    monkeypatch.setenv("FMGRASP_HOME", str(tmp_path / "home"))
    for var in ("FMGRASP_BROKER_URL", "FMGRASP_RESULT_BACKEND", "FMGRASP_QUEUE"):
        monkeypatch.delenv(var, raising=False)
    from workers import app as app_module

    app_module.configure()
    yield tmp_path / "home"
    app_module.configure()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def redis_url(tmp_path):
    exe = shutil.which("redis-server")
    if exe is None:
        pytest.fail("redis-server is not installed (.ci/run installs it: apt-get install redis-server)")
    port = _free_port()
    proc = subprocess.Popen([exe, "--port", str(port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no",
                             "--dir", str(tmp_path)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    import redis

    client = redis.Redis(host="127.0.0.1", port=port, socket_connect_timeout=1)
    deadline = time.monotonic() + 20
    while True:
        try:
            client.ping()
            break
        except redis.ConnectionError:
            if time.monotonic() > deadline or proc.poll() is not None:
                raise AssertionError("redis-server did not start")
            time.sleep(0.1)
    yield f"redis://127.0.0.1:{port}/0"
    proc.terminate()
    proc.wait(10)


def start_worker(env: dict, log_path: Path, concurrency: int = 1) -> subprocess.Popen:
    log = open(log_path, "w")
    proc = subprocess.Popen([FMGRASP, "worker", "--concurrency", str(concurrency), "--loglevel", "INFO"],
                            env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.monotonic() + 90
    while "ready" not in log_path.read_text():
        if proc.poll() is not None or time.monotonic() > deadline:
            raise AssertionError("worker did not start:\n" + log_path.read_text()[-3000:])
        time.sleep(0.3)
    return proc


def stop_worker(proc: subprocess.Popen) -> None:
    os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(30)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)


@pytest.fixture
def worker(tmp_path, redis_url):
    env = {**os.environ, "FMGRASP_HOME": str(tmp_path / "home"), "FMGRASP_BROKER_URL": redis_url}
    for var in ("FMGRASP_RESULT_BACKEND", "FMGRASP_QUEUE"):
        env.pop(var, None)
    proc = start_worker(env, tmp_path / "worker.log")
    yield env, tmp_path / "worker.log"
    stop_worker(proc)
