"""The service under faults, against a real Redis and real workers (issue-sized limits)."""

import json
import os
import subprocess
import time

import pytest

from conftest import FMGRASP

pytestmark = pytest.mark.redis

JOB = ["segments", "pliers", "--perception", "groundtruth", "--vertices", "0", "--json"]


def _redis(url: str):
    import redis

    return redis.Redis.from_url(url)


def test_unreadable_messages_are_dead_lettered_and_the_worker_keeps_serving(worker, redis_url):
    env, log = worker
    client = _redis(redis_url)
    envelope = {"headers": {"task": "fmgrasp.segment", "id": "bad-1"}, "content-type": "application/json",
                "content-encoding": "utf-8",
                "properties": {"body_encoding": "base64", "delivery_tag": "t1",
                               "delivery_info": {"exchange": "", "routing_key": "fmgrasp"}}}
    poison = [b"hello", b"[1, 2]", json.dumps({**envelope, "body": "%%% not base64"}),
              json.dumps({**envelope, "body": "bm90IGpzb24="})]  # base64 of "not json"
    for item in poison:
        client.lpush("fmgrasp", item)
    # a task message whose arguments are wrong: that task fails, nothing else
    client.lpush("fmgrasp", json.dumps({**envelope, "headers": {"task": "fmgrasp.segment", "id": "bad-2",
                                                                  "argsrepr": "", "kwargsrepr": ""},
                                        "body": "W1tdLCB7InBhcmFtcyI6IHsiY2x1c3RlcnMiOiAtMX19LCB7fV0="}))
    out = subprocess.run([FMGRASP, *JOB], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr + log.read_text()[-3000:]
    assert json.loads(out.stdout)["outputs"]["segment"]["summary"]["n_vertices"] > 0
    text = log.read_text()
    assert text.count("dropped an unreadable message") == 3 and "Can't decode message body" in text
    assert client.llen("fmgrasp.dead") == 3


def _wait_for(predicate, timeout: float, what: str):
    import time

    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.2)


def _stable(doc: dict) -> dict:
    from test_redis_worker import _stable as stable

    return stable(doc)


SCAN = ["scan", "cable", "-d", "2", "--views", "12"]


def _submit(env) -> str:
    out = subprocess.run([FMGRASP, *SCAN, "--no-wait", "--json"], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)["job_id"]


def _alive_keys(client) -> list:
    return client.keys("fmgrasp:fmgrasp:alive:*")


@pytest.mark.slow
@pytest.mark.parametrize("victim", ["main", "child"])
def test_a_killed_worker_loses_no_job_and_recovery_is_prompt(tmp_path, redis_url, victim):
    """SIGKILL the worker's main process (another worker takes over within a minute), or
    one of its pool processes (the task is redelivered at once); the job's results equal
    an undisturbed run's."""
    import os
    import signal
    import time

    from conftest import start_worker, stop_worker

    env = {**os.environ, "FMGRASP_HOME": str(tmp_path / "home"), "FMGRASP_BROKER_URL": redis_url}
    for var in ("FMGRASP_RESULT_BACKEND", "FMGRASP_QUEUE"):
        env.pop(var, None)
    reference = subprocess.run([FMGRASP, *SCAN, "--json"], capture_output=True, text=True, timeout=300,
                               env={**{k: v for k, v in env.items() if k != "FMGRASP_BROKER_URL"},
                                    "FMGRASP_HOME": str(tmp_path / "reference")})
    assert reference.returncode == 0, reference.stderr
    client = _redis(redis_url)
    first = start_worker(env, tmp_path / "first.log")
    job = _submit(env)
    _wait_for(lambda: _alive_keys(client), 120, "the scan to start")
    time.sleep(1.0)  # well inside the scan (several seconds)
    killed_at = time.monotonic()
    if victim == "main":
        os.kill(first.pid, signal.SIGKILL)
        for child in subprocess.run(["pgrep", "-P", str(first.pid)], capture_output=True, text=True).stdout.split():
            os.kill(int(child), signal.SIGKILL)  # the whole worker gone, pool included
        survivor = start_worker(env, tmp_path / "second.log")
    else:
        children = subprocess.run(["pgrep", "-P", str(first.pid)], capture_output=True, text=True).stdout.split()
        assert children, "no pool process to kill"
        for child in children:
            os.kill(int(child), signal.SIGKILL)
        survivor = first
    try:
        follow = subprocess.run([FMGRASP, "status", job, "--follow"], env=env, capture_output=True, text=True,
                                timeout=240)
        recovered_in = time.monotonic() - killed_at
        assert follow.returncode == 0 and "done" in follow.stdout, follow.stdout + follow.stderr
        assert recovered_in <= 60, f"the job completed {recovered_in:.0f} s after the kill"
        print(f"SIGKILL of the worker's {victim} process: the job completed {recovered_in:.1f} s later")
        res = subprocess.run([FMGRASP, "results", job, "--json"], env=env, capture_output=True, text=True, timeout=60)
        assert _stable(json.loads(res.stdout)) == _stable(json.loads(reference.stdout))
    finally:
        stop_worker(survivor)
        if victim == "main":
            stop_worker(first)


@pytest.mark.slow
def test_a_redis_restart_mid_job_loses_nothing_for_a_waiting_submitter(tmp_path, redis_url):
    import os
    import time

    from conftest import start_worker, stop_worker

    env = {**os.environ, "FMGRASP_HOME": str(tmp_path / "home"), "FMGRASP_BROKER_URL": redis_url}
    for var in ("FMGRASP_RESULT_BACKEND", "FMGRASP_QUEUE"):
        env.pop(var, None)
    client = _redis(redis_url)
    port = client.connection_pool.connection_kwargs["port"]
    worker = start_worker(env, tmp_path / "worker.log")
    try:
        submitter = subprocess.Popen([FMGRASP, *SCAN, "--json"], env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        _wait_for(lambda: _alive_keys(client), 120, "the scan to start")
        client.shutdown(nosave=True)  # every queue, result and registry entry gone
        time.sleep(3)
        restarted = subprocess.Popen(["redis-server", "--port", str(port), "--bind", "127.0.0.1", "--save", "",
                                      "--appendonly", "no", "--dir", str(tmp_path)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            out, err = submitter.communicate(timeout=300)
            assert submitter.returncode == 0, err[-3000:]
            doc = json.loads(out)
            assert [s["stage"] for s in doc["stages"]] == ["scan", "mesh"]
            assert doc["outputs"]["mesh"]["summary"]["watertight"] is True
            status = subprocess.run([FMGRASP, "status", doc["job_id"]], env=env, capture_output=True, text=True)
            assert "done" in status.stdout
        finally:
            restarted.terminate()
    finally:
        stop_worker(worker)


@pytest.mark.slow
def test_a_job_the_broker_forgot_is_reported_lost_and_resumes(tmp_path, redis_url):
    """--no-wait, then the broker restarts: status says lost (never running) with the
    command that resumes it; resume finishes the job."""
    import os
    import time

    from conftest import start_worker, stop_worker

    env = {**os.environ, "FMGRASP_HOME": str(tmp_path / "home"), "FMGRASP_BROKER_URL": redis_url}
    for var in ("FMGRASP_RESULT_BACKEND", "FMGRASP_QUEUE"):
        env.pop(var, None)
    client = _redis(redis_url)
    port = client.connection_pool.connection_kwargs["port"]
    job = _submit(env)  # no worker yet: the messages wait in the queue ...
    client.shutdown(nosave=True)  # ... and are lost
    time.sleep(2)
    restarted = subprocess.Popen(["redis-server", "--port", str(port), "--bind", "127.0.0.1", "--save", "",
                                  "--appendonly", "no", "--dir", str(tmp_path)],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_for(lambda: _ping(client), 20, "redis to restart")
        status = subprocess.run([FMGRASP, "status", job], env=env, capture_output=True, text=True, timeout=60)
        assert status.returncode == 0 and "lost" in status.stdout and f"fmgrasp resume {job}" in status.stdout
        worker = start_worker(env, tmp_path / "worker.log")
        try:
            resumed = subprocess.run([FMGRASP, "resume", job], env=env, capture_output=True, text=True, timeout=300)
            assert resumed.returncode == 0 and "done" in resumed.stdout, resumed.stdout + resumed.stderr
        finally:
            stop_worker(worker)
    finally:
        restarted.terminate()


def _ping(client) -> bool:
    try:
        return bool(client.ping())
    except Exception:
        return False


def test_a_submitter_with_no_worker_says_so_and_leaves_the_job_queued(tmp_path, redis_url, monkeypatch, caplog):
    """A broker and no worker: after STALL_S the waiting submitter says the job's tasks sit
    in the queue and none runs (not its header and then silence); interrupted, the job
    stays queued, and the message says so in words, not an exception's name."""
    import logging
    from dataclasses import replace

    from workers import app as app_module
    from workers import executor, jobs, service
    from workers.settings import load_settings

    monkeypatch.setenv("FMGRASP_HOME", str(tmp_path / "home"))
    monkeypatch.setattr(executor, "STALL_S", 0.5)
    s = replace(load_settings(), broker_url=redis_url, result_backend=redis_url)
    spec = {"object": "pliers", "deformation": 0, "perception": "groundtruth", "vertices": None, "region": 1}
    try:
        with caplog.at_level(logging.WARNING, logger="workers.executor"):
            with pytest.raises(service.JobDetached) as e:
                service.run_job("segments", spec, s, timeout=4)
    finally:
        app_module.configure()
    said = [r.getMessage() for r in caplog.records if "none is running" in r.getMessage()]
    assert len(said) == 1 and "1 task(s)" in said[0] and "'fmgrasp'" in said[0], caplog.text
    assert str(e.value).startswith("stopped waiting (it did not finish within 4 s)")
    [record] = jobs.list_jobs(s.jobs_dir)
    assert record["status"] == "running"
    assert _redis(redis_url).llen("fmgrasp") == 1  # the root task, still queued for a worker


def test_a_queued_job_whose_first_stages_are_cached_is_not_lost(tmp_path, redis_url, monkeypatch):
    """No worker yet, and the queued root tasks' artifacts are already cached (an earlier
    job made them): status must say the job waits, not that it is lost - it counted only
    uncached tasks as alive, and the later stages are not published until the roots run."""
    from dataclasses import replace

    from workers import app as app_module
    from workers import jobs, service
    from workers.settings import load_settings

    monkeypatch.setenv("FMGRASP_HOME", str(tmp_path / "home"))
    embedded = load_settings()
    for d in (0, 2):  # the two object meshes of a d0 -> d2 match, cached in this process
        service.run_job("segments", {"object": "pliers", "deformation": d, "perception": "groundtruth",
                                     "region": 1}, embedded)
    s = replace(embedded, broker_url=redis_url, result_backend=redis_url)
    try:
        record = service.run_job("match", {"object": "pliers", "deformation": 2, "perception": "groundtruth",
                                           "method": "icp"}, s, wait=False)
        assert _redis(redis_url).llen("fmgrasp") == 2  # the two roots wait for a worker
        refreshed = service.refresh(s, jobs.read_job(s.jobs_dir, record["job_id"]))
    finally:
        app_module.configure()
    assert refreshed["status"] == "running", refreshed
    # and that nothing runs yet, where a user reading "running" would think a worker had it
    assert refreshed["hint"].startswith("none of its stages is running: 2 wait in queue 'fmgrasp'; no worker"), refreshed
    assert refreshed["progress"]["running"] == 0


def test_a_waiting_submitter_stopped_by_sigterm_says_where_its_job_is(tmp_path, redis_url):
    """`fmgrasp segments ... --broker URL` (a real process, no worker) sent SIGTERM while it
    waits: exit 143 with the detached message (the job stays queued, `status` follows it),
    not a silent death."""
    import signal

    env = {**os.environ, "FMGRASP_HOME": str(tmp_path / "home"), "FMGRASP_BROKER_URL": redis_url,
           "FMGRASP_RESULT_BACKEND": redis_url}
    proc = subprocess.Popen([FMGRASP, "segments", "pliers", "--perception", "groundtruth", "--vertices", "0"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while _redis(redis_url).llen("fmgrasp") == 0:  # published: the submitter now waits
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.2)
        time.sleep(1.0)  # in its wait, past the publishing
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 143, err
    assert "stopped waiting (terminated): job " in err and "fmgrasp status" in err, err
    assert _redis(redis_url).llen("fmgrasp") == 1
