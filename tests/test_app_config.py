"""The Celery app's settings that the service relies on (docs/architecture.md, "Service")."""

from __future__ import annotations

from dataclasses import replace

from workers.app import app, configure, limits
from workers.settings import load_settings


def test_json_only_late_acks_and_one_task_at_a_time():
    conf = configure().conf
    assert conf.task_serializer == conf.result_serializer == "json"
    assert list(conf.accept_content) == ["json"]
    assert conf.task_acks_late and conf.task_reject_on_worker_lost
    assert conf.worker_prefetch_multiplier == 1


def test_visibility_timeout_covers_the_longest_task_but_not_by_hours():
    longest = max(hard for _, hard in limits().values())
    timeout = configure().conf.broker_transport_options["visibility_timeout"]
    assert longest < timeout <= longest + 600  # a killed worker's task comes back within ~20 min


def test_every_task_has_its_limits():
    configure()
    import workers.tasks  # noqa: F401  (registers the tasks)

    for stage, (soft, hard) in limits().items():
        task = app.tasks[f"fmgrasp.{stage}"]
        assert (task.soft_time_limit, task.time_limit) == (soft, hard) and soft < hard


def test_reconfiguring_switches_the_result_backend(monkeypatch):
    monkeypatch.delenv("FMGRASP_BROKER_URL", raising=False)
    eager = configure()
    assert eager.conf.task_always_eager
    assert type(eager.backend).__name__ == "CacheBackend"  # built now, on first use
    url = "redis://127.0.0.1:6379/15"
    try:
        conf = configure(replace(load_settings(), broker_url=url, result_backend=url))
        assert not conf.conf.task_always_eager
        assert type(conf.backend).__name__ == "RedisBackend"
    finally:
        configure()
    assert type(app.backend).__name__ == "CacheBackend"


def test_a_broker_given_on_the_command_line_brings_its_own_backend(monkeypatch):
    monkeypatch.setenv("FMGRASP_BROKER_URL", "redis://env:6379/0")
    monkeypatch.setenv("FMGRASP_RESULT_BACKEND", "redis://env-results:6379/1")
    assert load_settings().result_backend == "redis://env-results:6379/1"
    assert load_settings("redis://env:6379/0").result_backend == "redis://env-results:6379/1"  # same broker
    other = load_settings("redis://other:6379/0")
    assert (other.broker_url, other.result_backend) == ("redis://other:6379/0", "redis://other:6379/0")
    assert load_settings("amqp://guest@mq//").result_backend is None  # checked, and refused, at submit


def test_one_range_per_option_across_commands():
    """An option name means one thing everywhere: the same range in every command."""
    import typer

    from cli.main import app

    ranges: dict[str, dict] = {}

    def walk(cmd, path):
        if hasattr(cmd, "commands"):  # a group
            for name, sub in cmd.commands.items():
                walk(sub, [*path, name])
            return
        for p in cmd.params:
            lo, hi = getattr(p, "min", None), getattr(p, "max", None)
            if p.param_type_name == "option" and (lo is not None or hi is not None):
                for flag in p.opts:
                    ranges.setdefault(flag, {}).setdefault((lo, hi), []).append(" ".join(path))

    walk(typer.main.get_command(app), [])
    assert "--vertices" in ranges and "--trials" in ranges
    assert {flag: r for flag, r in ranges.items() if len(r) > 1} == {}


def test_a_match_gets_every_allowed_core_embedded_and_one_in_a_worker_process(monkeypatch):
    """`match_threads`: the embedded mode (stages in the CLI's own process) may use every
    core the process is allowed; a worker's pool process, whose siblings hold the other
    cores, one; FMGRASP_MATCH_THREADS overrides both and is validated."""
    import os

    import pytest

    from workers import threads
    from workers.app import _one_blas_thread
    from workers.settings import SetupError

    monkeypatch.delenv(threads.MATCH_THREADS_ENV, raising=False)
    monkeypatch.setattr(threads, "_in_worker_process", False)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2})
    assert threads.match_threads() == 3
    _one_blas_thread()  # what every pool process runs as it starts (worker_process_init)
    assert threads.match_threads() == 1
    monkeypatch.setenv(threads.MATCH_THREADS_ENV, "2")
    assert threads.match_threads() == 2
    for bad in ("0", "-1", "two"):
        monkeypatch.setenv(threads.MATCH_THREADS_ENV, bad)
        with pytest.raises(SetupError, match=threads.MATCH_THREADS_ENV):
            threads.match_threads()


def test_a_worker_process_limits_open3d_to_one_thread(monkeypatch):
    """oneTBB, under Open3D's raycasting queries, reads no OMP_NUM_THREADS: the worker's
    task sets Open3D's own limit (`one_open3d_thread`), once per process."""
    import open3d as o3d

    from workers import threads

    monkeypatch.setattr(threads, "_open3d_limited", False)
    o3d.utility.set_max_threads(0)
    try:
        before = o3d.utility.get_max_threads()
        threads.one_open3d_thread()
        assert o3d.utility.get_max_threads() == 1 and threads._open3d_limited
        o3d.utility.set_max_threads(0)
        threads.one_open3d_thread()  # once per process: the second call does nothing
        assert o3d.utility.get_max_threads() == before
    finally:
        o3d.utility.set_max_threads(0)
