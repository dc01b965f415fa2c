"""What every command shares: the broker option, settings, errors → exit codes, tables."""

from __future__ import annotations

import contextlib
import json
import logging
import sys
import traceback
from enum import Enum
from typing import Annotated, Any, Callable, Iterable, Optional, Sequence

import typer

from pipeline.errors import PipelineError
from workers.settings import Settings, load_settings

BrokerOption = Annotated[
    Optional[str],
    typer.Option(
        "--broker",
        help="Celery broker URL, e.g. redis://127.0.0.1:6379/0 (default: $FMGRASP_BROKER_URL; "
        "unset = run in this process, no workers needed).",
        show_default=False,
    ),
]
#: --broker of the commands that look at a job rather than run one (status, results, resume)
JobBrokerOption = Annotated[
    Optional[str],
    typer.Option(
        "--broker",
        help="The broker a broker job ran through, to ask it how the job stands (default: $FMGRASP_BROKER_URL, "
        "else the job's record alone).",
        show_default=False,
    ),
]
JsonOption = Annotated[bool, typer.Option("--json", help="Print machine-readable JSON on stdout.")]
NoWaitOption = Annotated[bool, typer.Option(
    "--no-wait", help="Submit to the broker, print the job id and return; follow with `fmgrasp status JOB`.")]


def choices(name: str, values) -> type[Enum]:
    """A str Enum of a stage's valid choices (from the one place they are defined), so
    `--help` lists them and Typer refuses anything else."""
    return Enum(name, {v: v for v in values}, type=str)


Perception = choices("Perception", ("scan", "groundtruth"))
Robot = choices("Robot", __import__("pipeline.evaluate.outcome", fromlist=["ROBOTS"]).ROBOTS)
Method = choices("Method", __import__("pipeline.match", fromlist=["METHODS"]).METHODS)
Refine = choices("Refine", ("bcicp", "zoomout", "none"))


def param_default(params_cls, name: str):
    """A stage parameter's default, from its Params dataclass (the one place it is set)."""
    return params_cls.field_info(name)["default"]


def param_option(params_cls, name: str, *flags: str, help: str | None = None, **kw):
    """A typer.Option whose range and help come from the stage's Params field."""
    info = params_cls.field_info(name)
    return typer.Option(*flags, min=info["lo"], max=info["hi"], help=help or info["help"], **kw)


def csv_option(value: str | None, valid, kind: str, convert=str) -> tuple:
    """A comma-separated option as a tuple of valid items (all of `valid` when None)."""
    if value is None:
        return tuple(valid)
    try:
        items = tuple(convert(v.strip()) for v in value.split(",") if v.strip())
    except ValueError:
        raise fail(f"{kind}s must be a comma-separated list; got {value!r}") from None
    listing = (f"{valid.start}-{valid.stop - 1}" if isinstance(valid, range) and valid.step == 1 and len(valid) > 5
               else ", ".join(map(str, valid)))  # `--workers 0` listed 1 to 64 one by one
    if not items:  # an empty value (an unset shell variable, say) is not "all of them"
        raise fail(f"no {kind} given in {value!r}; valid: {listing}")
    bad = [v for v in items if v not in valid]
    if bad:
        raise fail(f"unknown {kind} {', '.join(map(str, bad))}; valid: {listing}")
    return tuple(dict.fromkeys(items))


def settings_for(broker: str | None) -> Settings:
    """The settings of this command, checked: a malformed broker URL or an FMGRASP_HOME
    that is a file or cannot be created is a message and exit 2."""
    from pipeline.errors import PipelineError
    from workers.settings import check_home

    try:
        s = load_settings(broker)
        check_home(s.home)
        return s
    except PipelineError as e:
        raise fail(str(e)) from None


def fail(message: str, code: int = 2) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code)


@contextlib.contextmanager
def matcher_progress(enabled: bool):
    """The matcher's INFO lines (`pipeline.match`: the repairs of users' files and the
    long branches `fm` takes - restarts, shell and landmark candidates, seconds each) on
    stderr while the block runs in this process, so a match that takes a minute says
    why; nothing when not `enabled` (--json, or a broker's worker runs it: its log has them)."""
    if not enabled:
        yield
        return
    logger = logging.getLogger("pipeline.match")
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("  %(message)s"))
    level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)


#: Exit statuses of a command stopped by Ctrl-C and by SIGTERM (the shell's 128 + signal).
EXIT_INTERRUPTED, EXIT_TERMINATED = 130, 143


def _raise_stop(signum, frame):
    import signal

    from workers.executor import request_stop
    from workers.service import Terminated

    # raised here, and again at the next stage if a library swallows it
    request_stop(Terminated if signum == signal.SIGTERM else KeyboardInterrupt)


@contextlib.contextmanager
def _stops_as_interrupts():
    """Ctrl-C and SIGTERM raise KeyboardInterrupt / `Terminated` (a KeyboardInterrupt) in
    the main thread while inside, through `request_stop`, so that a stop a library swallows
    (trimesh's imports catch BaseException) is raised again at the next stage or poll.
    SIGTERM's default would end the process at once: a submitter stopped by a process
    manager then says where its job is, and an in-process job's record says failed, as on
    Ctrl-C. Only over Python's default handlers and in the main thread (signals are
    delivered there), so nesting and a caller's own handler are left alone."""
    import signal
    import threading

    defaults = {signal.SIGTERM: signal.SIG_DFL, signal.SIGINT: signal.default_int_handler}
    installed = []
    if threading.current_thread() is threading.main_thread():
        for signum, default in defaults.items():
            if signal.getsignal(signum) == default:
                signal.signal(signum, _raise_stop)
                installed.append(signum)
    try:
        yield
    finally:
        for signum in installed:
            signal.signal(signum, defaults[signum])
        if installed:
            from workers.executor import clear_stop

            clear_stop()


def run_guarded(fn: Callable[[], Any]) -> Any:
    """Run fn; a PipelineError (bad input, broken setup) becomes a message and exit 2, an
    interrupt (Ctrl-C, or SIGTERM: `_stops_as_interrupts`) a message and exit 130 / 143."""
    from workers.executor import NodeFailed
    from workers.service import JobDetached, JobInterrupted, Terminated, stop_reason

    try:
        with _stops_as_interrupts():
            return fn()
    except PipelineError as e:
        raise fail(str(e)) from None
    except NodeFailed as e:
        # a stage crashed (a bug): in this process its own traceback is the report to
        # make; a worker's is in that worker's log. Exit 1 as for a job where nothing succeeded
        if e.__cause__ is not None:
            traceback.print_exception(e.__cause__)
        where = "the traceback above" if e.__cause__ is not None else "the worker's log has the traceback"
        what = ("the machine refused it (disk space, permissions?)" if isinstance(e.error, OSError)
                else f"a bug ({where})")
        raise fail(f"{e} - {what}; the job's record keeps the error", code=1) from None
    except (JobDetached, JobInterrupted) as e:
        typer.echo(str(e), err=True)
        raise typer.Exit(EXIT_TERMINATED if e.terminated else EXIT_INTERRUPTED) from None
    except KeyboardInterrupt as e:
        typer.echo(stop_reason(e), err=True)
        raise typer.Exit(EXIT_TERMINATED if isinstance(e, Terminated) else EXIT_INTERRUPTED) from None
    except (ConnectionError, OSError) as e:
        if "connect" in str(e).lower() or "refused" in str(e).lower():
            raise fail(f"cannot reach the broker: {e}") from None
        raise


def check_writable(path) -> None:
    """Before long work whose result goes to the user-named file `path`: exit 2 now, not
    after it, where `path` is a directory or its nearest existing folder cannot take it."""
    import os
    from pathlib import Path

    path = Path(path).absolute()
    try:
        if path.is_dir():
            raise fail(f"{path} is a directory; name a file")
        folder = path.parent
        while not folder.exists():
            folder = folder.parent
    except OSError as e:  # a folder on the way that we may not look into
        raise fail(f"cannot write {path}: {e.strerror or e}") from None
    if not folder.is_dir():
        raise fail(f"cannot write {path}: {folder} is not a directory")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise fail(f"cannot write {path}: {folder} is not writable")


def writing(path, write: Callable[[Any], Any]) -> Any:
    """Write a user-named file through write(tmp): whole or not at all
    (`pipeline.atomicfile.write_replacing`), so an interrupted or failed write keeps the
    file that was there. A directory where a file should be, an unwritable place, a full
    disk become a message and exit 2, not a traceback."""
    from pathlib import Path

    from pipeline.atomicfile import write_replacing

    path = Path(path)
    if path.is_dir():
        raise fail(f"{path} is a directory; name a file")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        return run_guarded(lambda: write_replacing(path, write))
    except OSError as e:
        raise fail(f"cannot write {path}: {e.strerror or e}") from None


def progress(stage_result: dict) -> None:
    hit = "cache hit" if stage_result.get("cache_hit") else f"computed in {stage_result.get('seconds', 0):.2f} s"
    typer.echo(f"  {stage_result.get('stage', '?'):<12} {hit}", err=True)


def print_json(value: Any) -> None:
    typer.echo(json.dumps(value, indent=2, sort_keys=True, default=_json_default))


def _json_default(o):
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def table(headers: Sequence[str], rows: Iterable[Sequence[Any]], aligns: str | None = None) -> str:
    """A plain fixed-width table; `aligns` is one of 'l'/'r' per column (default: numbers right)."""
    raw = [list(r) for r in rows]
    cells = [[_fmt(c) for c in row] for row in raw]
    widths = [max([len(h)] + [len(r[i]) for r in cells]) for i, h in enumerate(headers)]
    if aligns is None:
        aligns = "".join("r" if raw and isinstance(raw[0][i], (int, float)) else "l" for i in range(len(headers)))
    def line(values):
        return "  ".join(v.rjust(w) if a == "r" else v.ljust(w) for v, w, a in zip(values, widths, aligns)).rstrip()
    out = [line(headers), line(["-" * w for w in widths])]
    out += [line(r) for r in cells]
    return "\n".join(out)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3f}"
    return str(v)


def reflow_help(app: typer.Typer) -> None:
    """Join the single line breaks of every command's docstring paragraphs (Typer keeps
    them in all but the first, so `--help` showed source-width lines broken again at the
    terminal's width). A paragraph of list items ("- ...") keeps its lines."""
    import inspect

    def reflow(doc: str | None) -> str | None:
        if not doc:
            return doc
        paragraphs = inspect.cleandoc(doc).split("\n\n")
        return "\n\n".join(p if p.lstrip().startswith(("-", "\b")) else " ".join(p.split("\n"))
                           for p in paragraphs)

    for info in app.registered_commands:
        if info.callback is not None:
            info.callback.__doc__ = reflow(info.callback.__doc__)
    if app.registered_callback and app.registered_callback.callback:
        cb = app.registered_callback.callback
        cb.__doc__ = reflow(cb.__doc__)
    for group in app.registered_groups:
        if group.typer_instance is not None:
            reflow_help(group.typer_instance)
