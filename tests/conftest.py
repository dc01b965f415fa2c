"""Fixtures: an embedded FMGRASP_HOME, and a private redis-server with a real worker."""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

FMGRASP = str(Path(sys.executable).with_name("fmgrasp"))

# The suite runs in two processes (`-n 2`) on two cores: embedded matches in more threads
# would only oversubscribe them. The threaded path has its own test
# (test_match_shells.py), and the maps do not depend on the count.
os.environ.setdefault("FMGRASP_MATCH_THREADS", "1")


@pytest.fixture
def home(tmp_path, monkeypatch):
    """An empty FMGRASP_HOME and the embedded (eager) mode, for one test."""
    monkeypatch.setenv("FMGRASP_HOME", str(tmp_path / "home"))
    for var in ("FMGRASP_BROKER_URL", "FMGRASP_RESULT_BACKEND", "FMGRASP_QUEUE", "FMGRASP_STORE"):
        monkeypatch.delenv(var, raising=False)
    from workers import app as app_module

    app_module.configure()
    yield tmp_path / "home"
    app_module.configure()


@pytest.fixture
def redis_url(tmp_path):
    """A redis-server of this test's own on a free port (never the shared one)."""
    from workers.localredis import private_redis

    if shutil.which("redis-server") is None:
        pytest.fail("redis-server is not installed (.ci/run installs it: apt-get install redis-server)")
    with private_redis(tmp_path) as url:
        yield url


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


def pytest_collection_modifyitems(config, items):
    """Files that hold a slow test run first (each file's tests kept together and in
    order): under pytest-xdist (`-n 2`, the README's command) the long service tests then
    run side by side from the start instead of leaving one process busy at the end."""
    heavy = {item.module.__name__ for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: item.module.__name__ not in heavy)
