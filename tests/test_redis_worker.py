"""Real Celery workers against a real Redis, driven by the CLI as a user would.

Each test starts its own `redis-server` on a free port (never the shared one) and a
worker with its own FMGRASP_HOME; every stage-running command must give, through the
broker, what it gives embedded (timings and ids aside).
"""

import json
import subprocess
import sys

import pytest

from conftest import FMGRASP

pytestmark = pytest.mark.redis


def _run(args, env, timeout=300):
    return subprocess.run([FMGRASP, *args], env=env, capture_output=True, text=True, timeout=timeout)


_VARYING = {"job_id", "seconds", "seconds_computed", "timings", "wall_seconds"}


def _stable(value):
    """A command's JSON without what differs between two runs of the same job."""
    if isinstance(value, dict):
        return {k: _stable(v) for k, v in value.items() if k not in _VARYING}
    if isinstance(value, list):
        return [_stable(v) for v in value]
    return value


def _stable_text(text: str) -> list[str]:
    return [line for line in text.splitlines() if not line.startswith("job ") and "timings (s)" not in line]


COMMANDS = {
    "segments": ["segments", "pliers", "--perception", "groundtruth", "--vertices", "0"],
    "scan": ["scan", "cable", "-d", "1", "--views", "9"],
    "match": ["match", "pliers", "-d", "2", "--perception", "groundtruth", "--vertices", "1000"],
    "run": ["run", "pliers", "-d", "1", "--trials", "1", "--perception", "groundtruth", "--robot", "floating",
            "--vertices", "1500"],
}


#: the worker tasks each command must have run through the broker
_TASKS = {"segments": ("fmgrasp.segment",), "scan": ("fmgrasp.scan", "fmgrasp.mesh"), "match": ("fmgrasp.match",),
          "run": ("fmgrasp.plan", "fmgrasp.transfer", "fmgrasp.evaluate")}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_command_through_a_worker_equals_the_embedded_run(worker, tmp_path, name):
    env, log = worker
    args = COMMANDS[name]
    embedded = {k: v for k, v in env.items() if k != "FMGRASP_BROKER_URL"}
    embedded["FMGRASP_HOME"] = str(tmp_path / "embedded-home")
    local = _run([*args, "--json"], embedded)
    assert local.returncode == 0, local.stderr
    remote = _run([*args, "--json"], env)
    assert remote.returncode == 0, f"{name} through the broker:\n{remote.stderr[-3000:]}"
    assert _stable(json.loads(remote.stdout)) == _stable(json.loads(local.stdout))
    # human output: the same table, now from the cache on both sides
    local_text, remote_text = _run(args, embedded), _run(args, env)
    assert remote_text.returncode == 0 and local_text.returncode == 0
    assert _stable_text(remote_text.stdout) == _stable_text(local_text.stdout)
    assert "cache hit" in remote_text.stdout + remote_text.stderr
    text = log.read_text()
    for task in _TASKS[name]:
        assert task in text, task  # the worker ran them
    assert "succeeded" in text


@pytest.mark.slow
def test_a_cached_job_through_a_worker_and_status_of_it(worker):
    env, log = worker
    cmd = [*COMMANDS["segments"], "--json"]
    first = _run(cmd, env)
    assert first.returncode == 0, first.stderr
    doc = json.loads(first.stdout)
    assert not any(st["cache_hit"] for st in doc["stages"]) and len(doc["outputs"]["segment"]["summary"]["segments"]) == 7
    second = json.loads(_run(cmd, env).stdout)
    assert all(st["cache_hit"] for st in second["stages"])
    assert second["outputs"]["segment"]["key"] == doc["outputs"]["segment"]["key"]
    assert "fmgrasp.segment" in log.read_text()
    status = _run(["status", doc["job_id"]], env)
    assert status.returncode == 0 and "done" in status.stdout
    # the no-op task `bench scale` times the queue with: a worker runs it and answers,
    # also after the app is configured again in the same process (as each job does)
    noop = subprocess.run([sys.executable, "-c", "from workers import app; from workers.tasks import noop; "
                           "app.configure(); noop.apply_async(args=[0]).get(timeout=60); "
                           "app.configure(); print(noop.apply_async(args=[41]).get(timeout=60) + 1)"],
                          env=env, capture_output=True, text=True, timeout=120)
    assert noop.returncode == 0 and noop.stdout.strip() == "42", noop.stderr


@pytest.mark.slow
def test_no_wait_submits_and_status_follows_the_job_to_its_result(worker):
    env, _ = worker
    out = _run([*COMMANDS["segments"], "--no-wait", "--json"], env, timeout=120)
    assert out.returncode == 0, out.stderr
    job_id = json.loads(out.stdout)["job_id"]
    follow = _run(["status", job_id, "--follow"], env, timeout=240)  # the submitter is gone: the backend has it
    assert follow.returncode == 0, follow.stderr
    assert "done" in follow.stdout and "segment" in follow.stderr  # stages reported as they finished
    res = json.loads(_run(["results", job_id, "--json"], env, timeout=60).stdout)
    assert res["outputs"]["segment"]["stage"] == "segment"
    assert len(res["outputs"]["segment"]["summary"]["segments"]) == 7
    assert res["outputs"]["region"]["summary"]["choice"] == "left_handle"
