"""The `fmgrasp` command line (docs/architecture.md: cli → workers → pipeline).

Commands build a job spec, hand it to `workers.service`, and print what comes back;
progress goes to stderr, results to stdout (`--json` for machines). Exit codes: 0 done,
1 a job ran but nothing succeeded, 2 bad input or broken setup.
"""

from __future__ import annotations

import shutil
from pathlib import Path
import subprocess
import sys
from typing import Annotated, Optional

import typer

from cli import bench_cmd, correspond_cmd, objects_cmd, run_cmd, stage_cmds, table1_cmd
from cli.common import (BrokerOption, JobBrokerOption, JsonOption, fail, print_json, progress, reflow_help, run_guarded, settings_for,
                        table)
from workers import jobs, recording, service
from workers.artifacts import StoreError, open_store

app = typer.Typer(
    name="fmgrasp",
    help="Grasp transfer across deformed objects by functional-map correspondence "
    "(de Farias et al., ICRA 2022), as a batch service of cached Celery stages.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=True,
)


def _version(value: bool) -> None:
    if value:
        from importlib.metadata import version

        typer.echo(f"fmgrasp {version('fmgrasp')}")
        raise typer.Exit()


@app.callback()
def _main(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
) -> None:
    """Grasp transfer across deformed objects by functional-map correspondence
    (de Farias et al., ICRA 2022), as a batch service of cached Celery stages."""
app.add_typer(objects_cmd.app, name="objects")
stage_cmds.register(app)
run_cmd.register(app)
table1_cmd.register(app)
correspond_cmd.register(app)
app.add_typer(bench_cmd.app, name="bench")

cache_app = typer.Typer(help="The artifact cache under $FMGRASP_HOME/artifacts.", no_args_is_help=True)
app.add_typer(cache_app, name="cache")

JobArg = Annotated[str, typer.Argument(help="Job id, as printed when the job was submitted (any letter case), "
                                             "or its first 4 or more characters.")]


def _job_id(text: str, jobs_dir) -> str:
    """The whole id of the job `text` names (`jobs.resolve_job_id`), or exit 2 saying why."""
    try:
        return jobs.resolve_job_id(jobs_dir, text)
    except jobs.InvalidJobIdError as e:
        raise fail(str(e)) from None
    except jobs.UnknownJobError as e:
        raise fail(f"{e} under {jobs_dir}") from None


def _record(job_id: str, broker: str | None) -> dict:
    s = settings_for(broker)
    job_id = _job_id(job_id, s.jobs_dir)
    try:
        return run_guarded(lambda: service.refresh(s, jobs.read_job(s.jobs_dir, job_id)))
    except jobs.UnknownJobError as e:
        raise fail(f"{e} under {s.jobs_dir}") from None


@app.command()
def status(
    job_id: JobArg,
    follow: Annotated[bool, typer.Option("--follow", "-f", help="Report stages as they finish, until the job ends.")] = False,
    broker: JobBrokerOption = None,
    json_: JsonOption = False,
) -> None:
    """Show a job's status (and, with --follow, its stages as they finish)."""
    r = _record(job_id, broker)
    if follow:
        if r["status"] not in ("done", "failed"):
            s = settings_for(broker)
            r = run_guarded(lambda: service.follow(s, r, progress))
        elif r.get("result"):  # finished before we looked: its stages, as they were reported
            for stage in r["result"]["stages"]:
                progress(stage)
    if json_:
        print_json({k: r.get(k) for k in ("job_id", "kind", "status", "mode", "created", "updated", "error", "spec",
                                          "hint", "progress")})
        return
    # the count is of the last look before the end: a finished job needs none
    done = r.get("progress") if r["status"] != "done" else None
    typer.echo(f"{r['job_id']}  {r['kind']}  {r['status']}" + (f"  ({r['error']})" if r.get("error") else "")
               + (f"  ({done['done']}/{done['total']} stages done)" if done else ""))
    if r.get("hint"):
        typer.echo(f"  {r['hint']}", err=True)


@app.command()
def resume(
    job_id: JobArg,
    wait: Annotated[bool, typer.Option("--wait/--no-wait", help="Follow the job to its end (default) or return.")] = True,
    broker: JobBrokerOption = None,
) -> None:
    """Publish again what a broker job has left undone (after a broker restart, or when its
    workers died); its finished stages come from the cache."""
    s = settings_for(broker)
    r = _record(job_id, broker)
    if r["status"] == "done":
        typer.echo(f"{r['job_id']}  {r['kind']}  done (nothing to resume)")
        return
    r = run_guarded(lambda: service.resume(s, r))
    typer.echo(f"{r['job_id']}: {r['resumed']} stage(s) published again", err=True)
    if wait:
        r = run_guarded(lambda: service.follow(s, r, progress))
        typer.echo(f"{r['job_id']}  {r['kind']}  {r['status']}" + (f"  ({r['error']})" if r.get("error") else ""))


@app.command()
def results(
    job_id: JobArg,
    export: Annotated[Optional[Path], typer.Option(
        "--export", help="Also write the job's maps to this directory, as `fmgrasp correspond` writes them: one "
                         ".npz per match (p2p_12, p2p_21, C_12 with fm, params) beside the two meshes (.ply) it "
                         "indexes; refused where the directory holds a file of that name with other content.")]
    = None,
    broker: JobBrokerOption = None,
    json_: JsonOption = False,
) -> None:
    """Print a finished job's results."""
    r = _record(job_id, broker)
    if r["status"] != "done":
        raise fail(f"job {r['job_id']} is {r['status']}" + (f": {r['error']}" if r.get("error") else ""), code=1)
    if export is not None:
        from workers.export import export_maps
        from workers.executor import get_store

        if export.exists() and not export.is_dir():
            raise fail(f"--export {export} is a file; name a directory")
        try:
            files = run_guarded(lambda: export_maps(get_store(), r, export))
        except OSError as e:
            raise fail(f"cannot write to --export {export}: {e.strerror or e}") from None
        typer.echo(f"wrote {len(files)} files to {export}", err=True)
    if json_:
        print_json({"job_id": r["job_id"], **r["result"]})  # as the command that ran it printed
        return
    stage_cmds.print_result(r["result"])


@app.command("jobs")
def list_jobs(
    limit: Annotated[int, typer.Option("--limit", "-n", min=0, help="Show the newest N jobs (0 = all).")] = 20,
    json_: JsonOption = False,
) -> None:
    """List the jobs recorded under $FMGRASP_HOME/jobs, oldest first (the newest --limit).

    An in-process job whose process died shows as failed, as `status` says; a broker job
    shows its last recorded status (`fmgrasp status JOB` asks the broker)."""
    s = settings_for(None)
    records = jobs.list_jobs(s.jobs_dir)
    if limit:
        records = records[-limit:]
    # local and cheap (is the pid alive): the same answer as `status` for embedded jobs
    records = [service.refresh(s, r) if r.get("mode") == "embedded" else r for r in records]
    if json_:
        print_json([{k: r.get(k) for k in ("job_id", "kind", "status", "created")} for r in records])
        return
    typer.echo(table(["job", "created", "kind", "status", "spec"],
                     [[r["job_id"], _date(r.get("created")), r["kind"], r["status"], _spec_text(r.get("spec", {}))]
                      for r in records]))


def _date(t: float | None) -> str:
    import datetime

    return "-" if t is None else datetime.datetime.fromtimestamp(t).strftime("%Y-%m-%d %H:%M:%S")


#: The spec keys that tell jobs apart, shown first in `jobs`; the rest follow by name.
_SPEC_FIRST = ("object", "objects", "target_object", "variant", "deformation", "deformations", "method", "methods",
               "region", "perception", "trial", "trials")
#: Longest spec text in the `jobs` table (a table1 or match spec runs to 200 characters,
#: which pushed every row past the terminal); `status JOB --json` has the whole spec.
SPEC_WIDTH = 100


def _spec_text(spec: dict, width: int = SPEC_WIDTH) -> str:
    """The spec as key=value, identifying keys first, unset and empty values left out,
    cut at `width` with an ellipsis."""
    keys = [k for k in _SPEC_FIRST if k in spec] + sorted(k for k in spec if k not in _SPEC_FIRST)
    def value(v):  # table1's objects are [name, region] pairs: pliers:left_handle
        if isinstance(v, (list, tuple)):
            return ",".join(":".join(map(str, x)) if isinstance(x, (list, tuple)) else str(x) for x in v)
        return str(v)

    text = " ".join(f"{k}={value(spec[k])}" for k in keys if spec[k] is not None and spec[k] != {} and spec[k] != [])
    return text if len(text) <= width else text[: width - 1] + "…"


@app.command()
def view(
    job_id: JobArg,
    print_: Annotated[bool, typer.Option("--print", help="Only list the recording files.")] = False,
    web: Annotated[bool, typer.Option("--web", help="Serve the web viewer over HTTP (for a headless machine) "
                                                    "instead of opening the native viewer.")] = False,
    port: Annotated[int, typer.Option(min=1, max=65535, help="HTTP port of the web viewer (--web).")] = 9090,
    bind: Annotated[str, typer.Option(help="Address the web viewer listens on (--web); 0.0.0.0 for every interface.")] = "127.0.0.1",
) -> None:
    """Open a whole job's Rerun recordings (one .rrd per stage and shape, one recording id)
    together: the blueprint lays out source | targets | match, then transfer, the simulated
    trials on the `sim_time` timeline, and their success and slip."""
    s = settings_for(None)
    job_id = _job_id(job_id, s.jobs_dir)
    files = recording.job_recordings(s.recordings_dir, job_id)
    if not files:
        raise fail(f"no recordings for job {job_id} under {s.recordings_dir}")
    if print_:
        for f in files:
            typer.echo(str(f))
        return
    if not web and _no_display():
        raise fail("no display to open the viewer on (DISPLAY and WAYLAND_DISPLAY unset): `--web` serves it over "
                   f"HTTP instead (e.g. over `ssh -L {port}:localhost:{port}`), `--print` lists the files")
    viewer = shutil.which("rerun")
    if viewer is None:
        raise fail("the `rerun` viewer is not on PATH (it comes with rerun-sdk); use --print to list the files")
    argv = [viewer, *map(str, files)]
    if web:
        argv += ["--serve-web", "--bind", bind, "--web-viewer-port", str(port)]
        typer.echo(f"serving {len(files)} recording files at http://{bind}:{port} (Ctrl-C stops)", err=True)
    raise typer.Exit(subprocess.call(argv))


def _no_display() -> bool:
    """On Linux the native viewer needs an X or Wayland display; without one it failed
    after binding its gRPC port on every interface."""
    import os

    return sys.platform.startswith("linux") and not any(
        os.environ.get(v) for v in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"))


@app.command()
def worker(
    concurrency: Annotated[int, typer.Option("--concurrency", "-c", min=1, help="Worker processes (one per core is a good start).")] = 1,
    broker: Annotated[Optional[str], typer.Option(
        "--broker", help="Celery broker URL whose queue to serve, e.g. redis://127.0.0.1:6379/0 (default: "
                         "$FMGRASP_BROKER_URL; a worker needs one).", show_default=False)] = None,
    loglevel: Annotated[str, typer.Option(help="Celery log level.")] = "INFO",
    hostname: Annotated[Optional[str], typer.Option(help="Worker node name (default fmgrasp@<host>).")] = None,
) -> None:
    """Start a Celery worker that runs fmgrasp stages from the broker's queue."""
    s = settings_for(broker)
    if s.eager:
        raise fail("a worker needs a broker: pass --broker redis://HOST:6379/0 or set FMGRASP_BROKER_URL")
    from workers import app as app_module

    app_module.configure(s)
    run_guarded(lambda: open_store(s))  # a bad FMGRASP_STORE: exit 2 now, not a failure in every task
    run_guarded(lambda: service.check_broker(s))  # an unreachable broker: exit 2 now, not retries for an hour
    # -E: task events on, so Flower and `celery inspect` see what the workers do
    argv = ["worker", f"--concurrency={concurrency}", f"--loglevel={loglevel}", "--pool=prefork", f"--queues={s.queue}",
            "-E", "-n", hostname or "fmgrasp@%h"]
    app_module.app.worker_main(argv)


@cache_app.command("info")
def cache_info(json_: JsonOption = False) -> None:
    """Where the cache is, how many artifacts per stage, and its size."""
    s = settings_for(None)
    store = run_guarded(lambda: open_store(s))
    per_stage: dict[str, int] = {}
    for key in store.keys():
        try:
            stage = store.get(key).stage
        except StoreError:  # damaged: counted here, recomputed when next needed
            stage = "(damaged)"
        per_stage[stage] = per_stage.get(stage, 0) + 1
    info = {"home": str(s.home), "store": store.location, "artifacts": sum(per_stage.values()),
            "bytes": store.size_bytes(), "per_stage": per_stage, "recordings_bytes": recording.size_bytes(s.recordings_dir),
            "jobs": len(jobs.list_jobs(s.jobs_dir))}
    if json_:
        print_json(info)
        return
    typer.echo(f"home       {info['home']}")
    typer.echo(f"store      {info['store']}")
    typer.echo(f"artifacts  {info['artifacts']}  ({info['bytes'] / 1e6:.1f} MB)")
    typer.echo(f"recordings {info['recordings_bytes'] / 1e6:.1f} MB, {info['jobs']} job records")
    for stage, n in sorted(per_stage.items()):
        typer.echo(f"  {stage:<14} {n}")


@cache_app.command("clear")
def cache_clear(
    yes: Annotated[bool, typer.Option("--yes", "-y", help="Don't ask (artifacts only, unless --all).")] = False,
    all_: Annotated[bool, typer.Option("--all", help="Also delete every recording and job record.")] = False,
) -> None:
    """Delete every cached artifact; asks whether recordings and job records go too."""
    s = settings_for(None)
    store = run_guarded(lambda: open_store(s))
    if not yes and not typer.confirm(f"delete all artifacts under {store.location}?"):
        typer.echo("nothing deleted")  # the user's choice, not a failure: exit 0
        return
    n = store.clear()
    typer.echo(f"deleted {n} artifacts")
    if not all_ and not yes:
        all_ = typer.confirm(f"also delete every recording ({s.recordings_dir}) and job record ({s.jobs_dir})?",
                             default=False)
    if all_:
        n_rec, n_jobs = recording.clear(s.recordings_dir), jobs.clear(s.jobs_dir)
        typer.echo(f"deleted the recordings of {n_rec} jobs and {n_jobs} job records")


reflow_help(app)


def main() -> None:
    from workers.threads import one_thread

    one_thread()
    app()


if __name__ == "__main__":
    main()
