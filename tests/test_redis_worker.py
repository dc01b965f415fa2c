"""A real Celery worker against the Redis at 127.0.0.1:6379, driven by the CLI."""

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

REDIS = "redis://127.0.0.1:6379/0"
FMGRASP = str(Path(sys.executable).with_name("fmgrasp"))

pytestmark = pytest.mark.redis


def _redis_up() -> bool:
    try:
        import redis

        return bool(redis.Redis.from_url(REDIS, socket_connect_timeout=1).ping())
    except Exception:
        return False


@pytest.fixture
def worker(tmp_path):
    if not _redis_up():
        pytest.fail("Redis does not answer at 127.0.0.1:6379 (.ci/run starts it; start redis-server yourself)")
    env = {**os.environ, "FMGRASP_HOME": str(tmp_path / "home"), "FMGRASP_BROKER_URL": REDIS,
           "FMGRASP_QUEUE": f"test-{uuid.uuid4().hex}"}  # a queue of our own: no other worker steals the job
    env.pop("FMGRASP_RESULT_BACKEND", None)
    log = open(tmp_path / "worker.log", "w")
    proc = subprocess.Popen([FMGRASP, "worker", "--concurrency", "1", "--loglevel", "INFO"],
                            env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.monotonic() + 90
    while "ready" not in (tmp_path / "worker.log").read_text():
        if proc.poll() is not None or time.monotonic() > deadline:
            raise AssertionError("worker did not start:\n" + (tmp_path / "worker.log").read_text()[-3000:])
        time.sleep(0.3)
    yield env, tmp_path / "worker.log"
    os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(30)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
    log.close()


def test_segments_run_on_a_real_worker(worker):
    env, log = worker
    cmd = [FMGRASP, "segments", "teddy", "--broker", REDIS, "--json"]
    first = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr
    doc = json.loads(first.stdout)
    assert doc["cache_hit"] is False and len(doc["summary"]["segments"]) == 7
    second = json.loads(subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300).stdout)
    assert second["cache_hit"] is True and second["key"] == doc["key"]
    # the work ran in the worker process, not in the CLI
    text = log.read_text()
    assert "fmgrasp.segment" in text and "succeeded" in text
    status = subprocess.run([FMGRASP, "status", doc["job_id"]], env=env, capture_output=True, text=True)
    assert status.returncode == 0 and "done" in status.stdout


def test_no_wait_submits_and_status_follows_the_job_to_its_result(worker):
    env, _ = worker
    out = subprocess.run([FMGRASP, "segments", "pliers", "--perception", "groundtruth", "--vertices", "0", "--no-wait", "--json"],
                         env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    job_id = json.loads(out.stdout)["job_id"]
    deadline = time.monotonic() + 240
    while True:  # the submitting process is gone: status asks the result backend
        st = json.loads(subprocess.run([FMGRASP, "status", job_id, "--json"], env=env,
                                       capture_output=True, text=True, timeout=60).stdout)
        if st["status"] in ("done", "failed") or time.monotonic() > deadline:
            break
        time.sleep(1)
    assert st["status"] == "done"
    res = json.loads(subprocess.run([FMGRASP, "results", job_id, "--json"], env=env,
                                    capture_output=True, text=True, timeout=60).stdout)
    assert res["stage"] == "segment" and len(res["summary"]["segments"]) == 7
    assert res["summary"]["region_request"] == "left_handle"
