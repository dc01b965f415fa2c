"""`fmgrasp bench scale`: the same batch with 1, 2, ... worker processes, and the queue's
own cost per task.

What it does, so the figures mean one thing:

1. A broker: `--broker` / `$FMGRASP_BROKER_URL`, or else a private `redis-server` on a
   free port. Its workers read a queue of their own (`fmgrasp-bench-<id>`), so workers
   already serving that broker neither help nor slow the measurement.
2. Warm-up: one worker computes the model's source branch (scan, mesh, segment, region,
   plan, convex parts) and one target in a fresh store.
3. For each worker count W: a copy of that warm store, W worker processes (one pool
   process each, as one would start them on W hosts), the batch — the full job on every
   target in `--deformations` x `--trials`, none of them the warm-up's target, so all
   target work (scan, mesh, match, transfer, evaluate) is cold — timed from submission
   to the last result; then the workers stop.
4. The no-op round trip: `fmgrasp.noop` sent and its result read back `--roundtrips`
   times, one at a time, with one idle worker.

Throughput is trials (evaluate results) per minute; the ratio is W workers' over one's.
Where the ratio falls short of W, two figures from the workers' own logs say why: the
summed run time of the batch's tasks (Celery's "succeeded in" lines) against one
worker's — more task time for the same tasks is the processes slowing each other on
the shared cores and memory — and busy, that task time over W x the wall time — what
is left is workers waiting (the batch's tail, the queue).
"""

from __future__ import annotations

import _thread
import contextlib
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Annotated, Iterator, Optional

import typer

from cli.common import (JsonOption, Perception, Robot, csv_option, fail, print_json, run_guarded,
                        settings_for, table)
from cli.run_cmd import run_spec
from pipeline import objects
from pipeline.errors import PipelineError
from workers.localredis import private_redis

_READY_TIMEOUT_S = 120.0
_SUCCEEDED = re.compile(r"Task fmgrasp\.(\w+)\[[^\]]+\] succeeded in ([0-9.]+)s")


def stage_seconds(logs: list[Path]) -> dict[str, float]:
    """Summed run time per stage of the tasks the worker logs `logs` report as succeeded
    (the no-op left out: it is not the batch's work); their sum is the batch's task time."""
    out: dict[str, float] = {}
    for log in logs:
        for m in _SUCCEEDED.finditer(log.read_text()):
            if m.group(1) != "noop":
                out[m.group(1)] = out.get(m.group(1), 0.0) + float(m.group(2))
    return out


@contextlib.contextmanager
def _environment(**values: str) -> Iterator[None]:
    """os.environ with `values` set, restored afterwards (the service reads its settings
    from the environment when asked)."""
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@contextlib.contextmanager
def _workers(n: int, env: dict, logdir: Path, phase: str) -> Iterator[None]:
    """`n` worker processes (`fmgrasp worker --concurrency 1` each, logs
    `logdir/worker-<phase>-<i>.log`), ready when yielded."""
    procs, logs = [], []
    tag = uuid.uuid4().hex[:6]
    try:
        for i in range(n):
            log = logdir / f"worker-{phase}-{i}.log"
            logs.append(log)
            with open(log, "w") as out:
                procs.append(subprocess.Popen(
                    [sys.executable, "-c", "from cli.main import main; main()", "worker", "--concurrency", "1",
                     "--loglevel", "INFO", "--hostname", f"bench{i}-{tag}@%h"],
                    env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True))
        deadline = time.monotonic() + _READY_TIMEOUT_S
        for proc, log in zip(procs, logs):
            while "ready" not in log.read_text():
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise fail(f"a benchmark worker did not start (log {log}):\n{log.read_text()[-2000:]}")
                time.sleep(0.2)
        # a worker that dies mid-batch makes the figures meaningless, and with one worker
        # nobody would finish the job: stop the wait (KeyboardInterrupt in the main thread)
        # and say why
        stop, died = threading.Event(), []

        def watch() -> None:
            while not stop.wait(0.5):
                for log in (log for proc, log in zip(procs, logs) if proc.poll() is not None):
                    died.append(log)
                    _thread.interrupt_main()
                    return

        threading.Thread(target=watch, daemon=True).start()
        try:
            yield
        except BaseException:
            if died:
                raise fail(f"a benchmark worker died mid-batch (log {died[0]}): no figures from this run") from None
            raise
        finally:
            stop.set()
    finally:
        for proc in procs:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, 15)
        for proc in procs:
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, 9)


def _run_job(kind: str, spec: dict) -> tuple[dict, float]:
    from workers import service
    from workers.settings import load_settings

    t0 = time.perf_counter()
    record = run_guarded(lambda: service.run_job(kind, spec, load_settings()))
    return record, time.perf_counter() - t0


def _roundtrips(n: int) -> list[float]:
    """Seconds per no-op round trip (send, a worker runs it, the result read back)."""
    from workers.tasks import noop

    # the app is configured for this broker by the job just run (configuring it again
    # would close the connection pool the task is sent through)
    noop.apply_async(args=[0]).get(timeout=60)  # connections up, the worker's pool warm
    out = []
    for i in range(n):
        t0 = time.perf_counter()
        value = noop.apply_async(args=[i]).get(timeout=60)
        out.append(time.perf_counter() - t0)
        if value != i:
            raise RuntimeError(f"noop returned {value!r} for {i}")
    return out


def bench_scale(
    workers: Annotated[str, typer.Option("--workers", help="Comma-separated worker process counts to compare.")] = "1,2",
    broker: Annotated[Optional[str], typer.Option(
        "--broker", help="A Redis broker for the benchmark's workers (default: $FMGRASP_BROKER_URL, else a private "
                         "redis-server it starts and stops).", show_default=False)] = None,
    object_: Annotated[str, typer.Option("--object", help="The object of the batch.")] = "pliers",
    deformations: Annotated[str, typer.Option("--deformations", "-d",
                                              help="Target deformations of the batch (the warm-up uses deformation 1, trial 1).")] = "2,3,4",
    trials: Annotated[int, typer.Option("--trials", "-t", min=1, max=100, help="Trials per target deformation.")] = 2,
    methods: Annotated[str, typer.Option("--methods", "-m", help="Correspondence methods of the batch.")] = "fm",
    roundtrips: Annotated[int, typer.Option("--roundtrips", min=10, max=100_000,
                                            help="No-op round trips to time.")] = 200,
    workdir: Annotated[Optional[Path], typer.Option("--workdir", help="Where the stores go (default: a temporary "
                                                                      "directory, removed afterwards).")] = None,
    json_: JsonOption = False,
) -> None:
    """Throughput of the full job with 1 and 2 (or more) worker processes on cold targets,
    their ratio, and the queue's overhead per task (a no-op round trip)."""
    counts = csv_option(workers, range(1, 65), "worker count", int)
    if object_ not in objects.OBJECT_NAMES:
        raise fail(f"unknown object {object_!r}; valid: {', '.join(objects.OBJECT_NAMES)}")
    spec, label = run_spec(object_, None, deformations, methods, trials, Robot.arm, Perception.scan,
                           objects.MESH_VERTICES, 7)
    if 1 in spec["deformations"]:
        raise fail("deformation 1 trial 1 is the warm-up's target: leave deformation 1 out of the batch")
    warm_spec = {**spec, "deformations": [1], "trials": 1}
    n_trials = len(spec["deformations"]) * trials * len(spec["methods"])
    given = settings_for(broker).broker_url
    root = Path(tempfile.mkdtemp(prefix="fmgrasp-bench-scale-", dir=workdir))
    queue = f"fmgrasp-bench-{uuid.uuid4().hex[:8]}"
    rows, latencies = [], []
    # every worker count starts from its own copy of the warm store: a shared FMGRASP_STORE
    # would serve the second count from the first's results and time nothing
    shared_store = os.environ.pop("FMGRASP_STORE", None)
    if shared_store:
        typer.echo(f"bench scale: FMGRASP_STORE ({shared_store}) ignored: each worker count gets a private store",
                   err=True)
    try:
        with (contextlib.nullcontext(given) if given else private_redis(root)) as url:
            base = {"FMGRASP_BROKER_URL": url, "FMGRASP_QUEUE": queue}
            warm = root / "warm"
            env = {**os.environ, **base, "FMGRASP_HOME": str(warm)}
            env.pop("FMGRASP_RESULT_BACKEND", None)
            typer.echo(f"bench scale: {label}; {n_trials} trials per batch, broker {url}, queue {queue}", err=True)
            with _environment(**base, FMGRASP_HOME=str(warm)), _workers(1, env, root, "warm-up"):
                _, seconds = _run_job("run", warm_spec)
                typer.echo(f"  warm-up (source branch + deformation 1): {seconds:.1f} s", err=True)
                latencies = _roundtrips(roundtrips)
            for n in counts:
                home = root / f"w{n}"
                shutil.copytree(warm / "artifacts", home / "artifacts")
                env = {**env, "FMGRASP_HOME": str(home)}
                with _environment(**base, FMGRASP_HOME=str(home)), _workers(n, env, root, f"{n}-workers"):
                    record, seconds = _run_job("run", spec)
                done = len(record["result"]["outputs"]["results"]["summary"]["trials"])
                stages = stage_seconds(sorted(root.glob(f"worker-{n}-workers-*.log")))
                busy_s = sum(stages.values())
                rows.append({"workers": n, "trials": done, "seconds": seconds, "trials_per_min": 60 * done / seconds,
                             "task_seconds": busy_s, "busy": busy_s / (n * seconds), "stage_seconds": stages})
                typer.echo(f"  {n} worker(s): {done} trials in {seconds:.1f} s", err=True)
    except PipelineError as e:  # no redis-server, or it did not start: a message and exit 2
        raise fail(str(e)) from None
    finally:
        shutil.rmtree(root, ignore_errors=True)
        if shared_store:
            os.environ["FMGRASP_STORE"] = shared_store
    one = next((r for r in rows if r["workers"] == 1), rows[0])
    for r in rows:
        r["speedup"] = r["trials_per_min"] / one["trials_per_min"]
        r["task_time_ratio"] = r["task_seconds"] / one["task_seconds"] if one["task_seconds"] else None
    ms = sorted(1e3 * x for x in latencies)
    noop = {"n": len(ms), "median_ms": statistics.median(ms), "p95_ms": ms[int(0.95 * (len(ms) - 1))],
            "max_ms": ms[-1]}
    if json_:
        print_json({"batch": label, "cores": os.cpu_count(), "rows": rows, "noop_roundtrip": noop})
        return
    typer.echo(table(["workers", "trials", "wall s", "trials/min", f"x {one['workers']} worker", "task s",
                      "task s ratio", "busy"],
                     [[r["workers"], r["trials"], f"{r['seconds']:.1f}", f"{r['trials_per_min']:.2f}",
                       f"{r['speedup']:.2f}", f"{r['task_seconds']:.1f}",
                       "-" if r["task_time_ratio"] is None else f"{r['task_time_ratio']:.2f}", f"{100 * r['busy']:.0f} %"]
                      for r in rows], aligns="rrrrrrrr"))
    others = [r for r in rows if r is not one]
    if others and one["stage_seconds"]:
        # where the processes slow each other: each stage's task time against one worker's
        typer.echo(table(["stage", f"{one['workers']} worker s", *[f"{r['workers']} workers x" for r in others]],
                         [[st, f"{sec:.1f}", *[f"{r['stage_seconds'].get(st, 0.0) / sec:.2f}" for r in others]]
                          for st, sec in sorted(one["stage_seconds"].items(), key=lambda kv: -kv[1]) if sec > 0],
                         aligns="lr" + "r" * len(others)))
    typer.echo(f"no-op round trip: median {noop['median_ms']:.1f} ms, p95 {noop['p95_ms']:.1f} ms, "
               f"max {noop['max_ms']:.1f} ms over {noop['n']} (target <= 20 ms)")
    typer.echo(f"batch: {label}; {os.cpu_count()} cores; targets: 2 workers >= 1.8x one")
    typer.echo("task s: the batch's summed task run time (its ratio to one worker's above 1: the processes slow "
               "each other); busy: task s / (workers x wall s)")
