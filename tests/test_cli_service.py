"""Service commands: cache info/clear, jobs, status/results/view errors, worker without broker."""

import json

import pytest
from typer.testing import CliRunner

from cli.main import app

runner = CliRunner()


def test_cache_info_counts_per_stage_and_clear_empties_it(home):
    assert runner.invoke(app, ["segments", "pliers", "--perception", "groundtruth", "--vertices", "0", "--json"]).exit_code == 0
    info = json.loads(runner.invoke(app, ["cache", "info", "--json"]).stdout)
    assert info["per_stage"] == {"object_mesh": 1, "segment": 1, "region": 1} and info["bytes"] > 10_000
    assert info["home"] == str(home) and info["jobs"] == 1 and info["recordings_bytes"] > 10_000
    out = runner.invoke(app, ["cache", "clear", "--yes"])
    assert out.exit_code == 0 and "deleted 3 artifacts" in out.stdout
    assert json.loads(runner.invoke(app, ["cache", "info", "--json"]).stdout)["artifacts"] == 0
    assert json.loads(runner.invoke(app, ["jobs", "--json"]).stdout) != []  # --yes: artifacts only
    # the next run recomputes
    again = json.loads(runner.invoke(app, ["segments", "pliers", "--perception", "groundtruth", "--vertices", "0", "--json"]).stdout)
    assert not any(st["cache_hit"] for st in again["stages"])
    # declined, nothing goes and that is no failure
    out = runner.invoke(app, ["cache", "clear"], input="n\n")
    assert out.exit_code == 0 and "nothing deleted" in out.stdout
    assert json.loads(runner.invoke(app, ["cache", "info", "--json"]).stdout)["artifacts"] == 3
    # asked, the user may let recordings and job records go too
    out = runner.invoke(app, ["cache", "clear"], input="y\ny\n")
    assert out.exit_code == 0 and "deleted the recordings of 2 jobs and 2 job records" in out.stdout
    info = json.loads(runner.invoke(app, ["cache", "info", "--json"]).stdout)
    assert (info["artifacts"], info["jobs"], info["recordings_bytes"]) == (0, 0, 0)


def test_jobs_lists_every_job_with_its_status(home):
    ok = json.loads(runner.invoke(app, ["segments", "cable", "--perception", "groundtruth", "--vertices", "0", "--json"]).stdout)
    bad = runner.invoke(app, ["segments", "cable", "--perception", "groundtruth", "--vertices", "0", "--region", "nose"])
    assert bad.exit_code == 2 and "nose" in bad.output and "plug" in bad.output  # refused before anything ran
    # a region by segment index, checked against -k before anything runs
    assert runner.invoke(app, ["segments", "cable", "-k", "3", "--region", "3"]).exit_code == 2
    late = runner.invoke(app, ["segments", "cable", "--perception", "groundtruth", "--vertices", "0", "-k", "3",
                               "--region", "2"])
    assert late.exit_code == 0
    listed = json.loads(runner.invoke(app, ["jobs", "--json"]).stdout)
    assert [j["status"] for j in listed] == ["done", "done"]
    assert listed[0]["job_id"] == ok["job_id"]
    text = runner.invoke(app, ["jobs", "--limit", "1"]).stdout
    assert listed[1]["job_id"] in text and ok["job_id"] not in text and "202" in text  # the date


def test_the_jobs_table_shows_a_spec_by_what_tells_jobs_apart():
    """Identifying keys first, unset ones left out, lists as commas, a long spec cut (the
    table1 spec ran every row past the terminal)."""
    from cli.main import SPEC_WIDTH, _spec_text

    spec = {"vertices": 3000, "object": "pliers", "params": {}, "target_object": "pliers-b", "deformation": 2,
            "method": "fm", "seed": None}
    assert _spec_text(spec) == "object=pliers target_object=pliers-b deformation=2 method=fm vertices=3000"
    table1 = {"objects": [["pliers", "left_handle"], ["cable", 1]], "deformations": [1, 2, 3, 4], "variant": "b",
              "methods": ["fm", "cpd"], "views": 15, **{f"extra_{i}": "x" * 10 for i in range(10)}}
    text = _spec_text(table1)
    assert text.startswith("objects=pliers:left_handle,cable:1 variant=b deformations=1,2,3,4 methods=fm,cpd ")
    assert len(text) == SPEC_WIDTH and text.endswith("…")


def test_unknown_or_malformed_jobs_exit_2(home):
    for cmd in ("status", "results", "view"):
        assert runner.invoke(app, [cmd, "not-a-job"]).exit_code == 2
        assert runner.invoke(app, [cmd, "0b0b0b0b-0b0b-4b0b-8b0b-0b0b0b0b0b0b"]).exit_code == 2


def test_worker_needs_a_broker(home):
    out = runner.invoke(app, ["worker"])
    assert out.exit_code == 2 and "--broker" in out.output


def test_no_wait_needs_a_broker(home):
    out = runner.invoke(app, ["segments", "teddy", "--no-wait"])
    assert out.exit_code == 2 and "broker" in out.output


def test_an_unreachable_or_incomplete_broker_is_a_message_and_exit_2(home):
    out = runner.invoke(app, ["segments", "teddy", "--broker", "redis://127.0.0.1:1/0", "--no-wait"])
    assert out.exit_code == 2 and "cannot reach the broker redis://127.0.0.1:1/0" in out.output
    out = runner.invoke(app, ["segments", "teddy", "--broker", "memory://"])
    assert out.exit_code == 2 and "no result backend" in out.output
    assert json.loads(runner.invoke(app, ["jobs", "--json"]).stdout) == []  # nothing was submitted


def _job_record(home, **fields):
    import socket
    import uuid

    from workers import jobs

    record = {"job_id": str(uuid.uuid4()), "kind": "segments", "spec": {"object": "teddy"},
              "status": "running", "created": 0.0, "nodes": [], "result": None, "error": None,
              "host": socket.gethostname(), **fields}
    jobs.write_job(home / "jobs", record)
    return record["job_id"]


def test_an_embedded_job_whose_process_died_is_reported_interrupted(home):
    import subprocess

    dead = subprocess.Popen(["true"])
    dead.wait()
    job = _job_record(home, mode="embedded", pid=dead.pid)
    out = runner.invoke(app, ["status", job])
    assert out.exit_code == 0 and "failed" in out.stdout and f"pid {dead.pid}" in out.stdout
    alive = _job_record(home, mode="embedded", pid=__import__("os").getpid())
    assert "running" in runner.invoke(app, ["status", alive]).stdout  # this process is alive


def test_a_broker_job_read_without_a_broker_says_how_to_follow_it(home):
    job = _job_record(home, mode="broker", broker="redis://127.0.0.1:6379/0", graph="a" * 64)
    out = runner.invoke(app, ["status", job, "--json"])
    assert out.exit_code == 0
    r = json.loads(out.stdout)
    assert r["status"] == "running" and "--broker" in r["hint"] and "redis://127.0.0.1:6379/0" in r["hint"]


def test_broker_urls_lose_their_password_in_messages():
    from workers.service import redact

    assert redact("redis://:s3cret@host:6379/0") == "redis://:***@host:6379/0"
    assert redact("amqp://guest:guest@localhost//") == "amqp://guest:***@localhost//"
    assert redact("redis://127.0.0.1:6379/0") == "redis://127.0.0.1:6379/0"


def test_jobs_shows_a_dead_in_process_job_as_failed_as_status_does(home):
    """`jobs` must not list a job as running whose process is gone (killed mid-job)."""
    import socket
    import subprocess

    from workers import jobs

    gone = subprocess.Popen(["true"])
    gone.wait()  # a pid that ran and ended
    record = jobs.create_job(home / "jobs", "match", {"object": "pliers"}, None)
    jobs.write_job(home / "jobs", {**record, "status": "running", "host": socket.gethostname(), "pid": gone.pid})
    listed = json.loads(runner.invoke(app, ["jobs", "--json"]).stdout)
    assert [j["status"] for j in listed] == ["failed"]
    # any letter case names the job
    out = runner.invoke(app, ["status", record["job_id"].upper(), "--json"])
    assert out.exit_code == 0 and "interrupted" in json.loads(out.stdout)["error"]


def test_a_finished_record_keeps_no_progress_of_an_earlier_look(home):
    """`status --follow` on a job seen half-done wrote "done" beside the old 4/6 count."""
    from workers import jobs

    record = jobs.create_job(home / "jobs", "match", {"object": "pliers"}, None)
    looked = {**record, "status": "lost", "progress": {"done": 4, "total": 6}, "error": "no worker has ..."}
    jobs.write_job(home / "jobs", {**looked, "status": "running"})
    done = jobs.write_job(home / "jobs", {**looked, "status": "done", "result": {}})
    assert "progress" not in done and "error" not in done
    assert jobs.read_job(home / "jobs", record["job_id"]) == done
    failed = jobs.write_job(home / "jobs", {**looked, "status": "failed"})
    assert "progress" not in failed and failed["error"] == "no worker has ..."
    running = jobs.write_job(home / "jobs", {**looked, "status": "running"})
    assert running["progress"] == {"done": 4, "total": 6}


def test_an_empty_list_option_is_an_error_not_every_item(home):
    """`-d "$DEFS"` with DEFS unset must not run every deformation."""
    for args in (["run", "pliers", "-d", ""], ["table1", "-d", " , "], ["run", "pliers", "-m", ""]):
        out = runner.invoke(app, args)
        assert out.exit_code == 2 and "given" in out.output, (args, out.output)
    assert json.loads(runner.invoke(app, ["jobs", "--json"]).stdout) == []  # nothing was submitted


def test_an_interrupted_in_process_job_says_what_is_kept(home, monkeypatch):
    """Ctrl-C in an embedded job: exit 130, the record failed as "interrupted", and the
    message says the finished stages are kept (not for commands that cache nothing)."""
    from workers import executor

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(executor, "run_embedded", interrupted)
    out = runner.invoke(app, ["segments", "pliers", "--perception", "groundtruth", "--vertices", "0"])
    assert out.exit_code == 130 and "the stages that finished are cached" in out.stderr, out.output
    [listed] = json.loads(runner.invoke(app, ["jobs", "--json"]).stdout)
    assert listed["status"] == "failed"
    assert json.loads(runner.invoke(app, ["status", listed["job_id"], "--json"]).stdout)["error"] == "interrupted"


def test_a_stage_that_crashes_in_process_is_named_with_its_traceback(home, monkeypatch):
    """A bug in a stage (not a PipelineError): the stage's own traceback, then one line
    that names the stage and says it is a bug, exit 1 (the README's code for it); the
    record keeps the error. It was a bare traceback."""
    from pipeline import segment

    def boom(*a, **k):
        raise RuntimeError("boom")

    monkeypatch.setattr(segment, "segment", boom)
    out = runner.invoke(app, ["segments", "pliers", "--perception", "groundtruth", "--vertices", "0"])
    assert out.exit_code == 1, out.output
    assert "Traceback" in out.stderr and 'raise RuntimeError("boom")' in out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith("error: stage segment failed: RuntimeError: boom - a bug (the traceback above)"), last
    [listed] = json.loads(runner.invoke(app, ["jobs", "--json"]).stdout)
    record = json.loads(runner.invoke(app, ["status", listed["job_id"], "--json"]).stdout)
    assert record["status"] == "failed" and "RuntimeError: boom" in record["error"]
    # the machine, not the code: no "a bug"
    def full(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(segment, "segment", full)
    out = runner.invoke(app, ["segments", "pliers", "--perception", "groundtruth", "--vertices", "0", "-k", "6"])
    last = out.stderr.strip().splitlines()[-1]
    assert out.exit_code == 1 and "No space left on device - the machine refused it" in last, last


@pytest.mark.parametrize("then_fails", [False, True])
@pytest.mark.parametrize("signame,code,said", [("SIGTERM", 143, "terminated"), ("SIGINT", 130, "interrupted")])
def test_a_stop_a_library_swallows_is_raised_again_at_the_next_stage(home, monkeypatch, signame, code, said,
                                                                      then_fails):
    """trimesh wraps its optional imports in `except BaseException`: a SIGTERM (or Ctrl-C)
    landing there was lost and the job ran to its end. The stop is remembered and raised
    at the next node - or in place of the error the swallow then caused (then_fails:
    trimesh, stopped mid-import, raised a TypeError on the class it had not imported, and
    the stop was reported as a crash with exit 1)."""
    import signal

    from pipeline import segment
    from workers import executor

    real = segment.segment
    handlers = {}

    def swallowing(*a, **k):
        try:
            handlers[getattr(signal, signame)](getattr(signal, signame), None)  # the signal lands
        except BaseException:  # noqa: BLE001 - the library's swallow
            pass
        if then_fails:
            raise TypeError("unsupported operand type(s) for |: 'ExceptionWrapper' and 'NoneType'")
        return real(*a, **k)

    defaults = {signal.SIGTERM: signal.SIG_DFL, signal.SIGINT: signal.default_int_handler}
    monkeypatch.setattr(segment, "segment", swallowing)
    monkeypatch.setattr(signal, "getsignal", lambda s: handlers.get(s, defaults.get(s)))  # as in a command's process
    monkeypatch.setattr(signal, "signal", lambda s, h: handlers.__setitem__(s, h))
    out = runner.invoke(app, ["segments", "pliers", "--perception", "groundtruth", "--vertices", "0"])
    assert out.exit_code == code and f"{said}: job" in out.stderr, out.output
    assert executor._pending_stop is None  # cleared with the handler
    assert handlers == defaults  # and the defaults put back
    [listed] = json.loads(runner.invoke(app, ["jobs", "--json"]).stdout)
    assert json.loads(runner.invoke(app, ["status", listed["job_id"], "--json"]).stdout)["error"] == said


def test_sigterm_stops_an_in_process_job_as_an_interrupt_named_for_it(home):
    """SIGTERM (a process manager stopping the command) mid-job, to a real process: exit
    143, "terminated" in the message and in the record, as Ctrl-C's 130 and "interrupted"."""
    import os
    import signal
    import subprocess
    import time

    from conftest import FMGRASP
    from workers import jobs
    from workers.settings import load_settings

    jobs_dir = load_settings().jobs_dir
    proc = subprocess.Popen([FMGRASP, "match", "pliers", "-d", "1"], env=os.environ.copy(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not [r for r in jobs.list_jobs(jobs_dir) if r["status"] == "running"]:  # scanning, ~10 s of work
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.1)
        time.sleep(1.0)  # inside the job's stages, past the record's writing
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 143 and "terminated: job" in err, err
    [record] = jobs.list_jobs(jobs_dir)
    assert (record["status"], record["error"]) == ("failed", "terminated")


def test_a_job_is_named_by_the_first_characters_of_its_id(home):
    """As git takes a commit: 4 or more leading characters that name one recorded job."""
    out = runner.invoke(app, ["segments", "pliers", "--perception", "groundtruth", "--vertices", "0", "--json"])
    assert out.exit_code == 0, out.output
    [listed] = json.loads(runner.invoke(app, ["jobs", "--json"]).stdout)
    job_id = listed["job_id"]
    for cmd in ("status", "results"):
        r = runner.invoke(app, [cmd, job_id[:8].upper(), "--json"])
        assert r.exit_code == 0 and json.loads(r.stdout)["job_id"] == job_id, r.output
    from workers import jobs

    twin = job_id[:6] + ("0" if job_id[6] != "0" else "1") + job_id[7:]  # shares the first six
    jobs.write_job(home / "jobs", {"job_id": twin, "kind": "segments", "status": "done", "spec": {}})
    for prefix, code, said in ((job_id[:6], 2, f"job id '{job_id[:6]}' names 2 jobs"),
                               (job_id[:7], 0, job_id),
                               (job_id[:3], 2, "its first 4 or more characters"),
                               ("ffff-", 2, "no job starting ffff-"),
                               ("../x", 2, "invalid job id '../x'")):
        r = runner.invoke(app, ["status", prefix])
        assert r.exit_code == code and said in " ".join(r.output.split()), (prefix, r.output)
