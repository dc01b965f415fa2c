"""`fmgrasp table1`: the paper's Table I — 4 objects x 4 deformations x 3 trials, every
correspondence method through the same pipeline — with every trial written down."""

from __future__ import annotations

import csv
import json
import platform
import sys
import time
from pathlib import Path
from typing import Annotated, Optional

import typer

from cli.common import (BrokerOption, JsonOption, Perception, Robot, csv_option, fail, param_default, print_json,
                        run_guarded, settings_for)
from cli.run_cmd import MethodsOption, RobotOption, TrialsOption
from cli.objectref import put_user_objects, resolve
from cli.stage_cmds import DEFAULT_VERTICES, PerceptionOption, VerticesOption, mesh_spec, region_choice
from cli.table1_view import table_lines, trial_lines
from pipeline import objects
from pipeline.atomicfile import write_replacing
from pipeline.evaluate.params import EvaluateParams
from pipeline.match import METHODS
from pipeline.segment import SegmentParams
from workers import service

#: The paper's objects and regions (its Table I); `objects.region_part` builds no mesh,
#: so importing the CLI stays cheap.
PAPER_REGIONS = {name: objects.region_part(name) for name in objects.OBJECT_NAMES}
#: table1 segments every source with k-means at the default size (it has no --clusters)
CLUSTERS = param_default(SegmentParams, "clusters")


class TrialProgress:
    """Trials done / total with an ETA, on stderr, as the evaluate nodes land."""

    def __init__(self, total: int):
        self.total, self.done, self.t0, self.first = total, 0, time.monotonic(), None

    def __call__(self, result: dict) -> None:
        if result.get("stage") != "evaluate":
            return
        self.done += 1
        now = time.monotonic()
        elapsed = now - self.t0
        # the rate since the first trial landed: before it the workers scan and match,
        # and a rate from the start would put the ETA at hours
        self.first = self.first or now
        rate = (self.done - 1) / (now - self.first) if self.done > 1 and now > self.first else 0.0
        eta = f"{(self.total - self.done) / rate / 60:.1f} min" if rate else "?"
        s = result["summary"]
        ctx = result["contexts"][0]
        verdict = "held" if s["shake"] else s["failure"] or "dropped"
        typer.echo(f"  trial {self.done}/{self.total}  {s['object']} C{s['deformation']} t{ctx['trial']} "
                   f"{ctx.get('method', '?'):<4} {verdict:<22} {'(cached) ' if result['cache_hit'] else ''}"
                   f"elapsed {elapsed / 60:.1f} min, ETA {eta}", err=True)


def table1(
    methods: MethodsOption = ",".join(METHODS),
    trials: TrialsOption = 3,
    robot: RobotOption = Robot(param_default(EvaluateParams, "robot")),
    perception: PerceptionOption = Perception.scan,
    objects_: Annotated[Optional[str], typer.Option(
        "--objects", help="Comma-separated objects, each optionally with its region as NAME:PART or "
                          "NAME:SEGMENT (default: the paper's four with their regions; an imported object "
                          "needs its region).")] = None,
    deformations: Annotated[Optional[str], typer.Option(
        "--deformations", "-d", help="Comma-separated target deformations (default 1-4, those an imported object has; 0-4 with --variant).")] = None,
    variant: Annotated[Optional[str], typer.Option(
        "--variant", help="Transfer each object's grasps to its variant NAME-VARIANT (e.g. b: teddy -> teddy-b) "
                          "instead of to its own deformations.")] = None,
    vertices: VerticesOption = DEFAULT_VERTICES,
    out: Annotated[Path, typer.Option("--out", help="Directory for table1.md, .csv, .json and .png.")] = Path("table1"),
    broker: BrokerOption = None,
    json_: JsonOption = False,
) -> None:
    """Reproduce the paper's Table I: Lift / Rot. / Shake / Part per object and
    configuration for every method, totals per method beside the paper's.

    With --broker and `fmgrasp worker` processes the trials fan out across workers; an
    interrupted run resumed with the same command reuses every cached artifact."""
    mesh_spec("pliers", 1, perception, vertices, None, 15)  # the shared checks of the shape options
    method_list = csv_option(methods, METHODS, "method")
    first = 0 if variant else 1
    defs = csv_option(deformations, range(first, objects.N_DEFORMATIONS), "deformation", int)
    robot, perception = Robot(robot).value, Perception(perception).value
    chosen, imported = [], {}
    items = list(PAPER_REGIONS) if objects_ is None else [i for i in objects_.split(",") if i.strip()]
    if not items:
        raise fail(f"no object given in {objects_!r}; valid: {', '.join(PAPER_REGIONS)} or imported objects")
    for item in items:
        name, _, part = item.strip().partition(":")
        ref = resolve(name)
        if variant is not None:
            kind = [v.rpartition("-")[2] for v in objects.VARIANT_NAMES
                    if not ref.imported and objects.base_object(v) == name]
            if ref.imported or variant not in kind:
                raise fail(f"--variant {variant!r}: {name} has no variant {name}-{variant}"
                           + (f"; valid: {', '.join(kind)}" if kind else " (imported objects have none)"))
        if ref.imported:
            imported[name] = ref.spec
            if deformations is None and max(defs) >= ref.n_deformations:
                # the default: the deformations every object named has
                defs = [d for d in defs if d < ref.n_deformations]
                typer.echo(f"table1: {name} has deformations 1-{ref.n_deformations - 1}: the table's "
                           f"columns are C{', C'.join(map(str, defs))}", err=True)
            bad = [d for d in defs if d >= ref.n_deformations]
            if bad:
                valid = ", ".join(map(str, range(1, ref.n_deformations)))
                raise fail(f"unknown deformation {', '.join(map(str, bad))} of {name}; valid: {valid} "
                           "(--deformations)")
        choice = region_choice(name, part or None, option=f"--objects {name}:SEGMENT")
        if isinstance(choice, int) and choice >= CLUSTERS:  # before any scan, as `run` checks it
            raise fail(f"--objects {item.strip()}: there are {CLUSTERS} segments (0-{CLUSTERS - 1})")
        if [name, choice] in chosen:
            continue  # named twice: one row, its trials once
        if any(c[0] == name for c in chosen):
            # rows and totals are per object: two regions of one object would share a row
            raise fail(f"--objects names {name} with two regions; the table has one row per object: run "
                       "table1 once per region")
        chosen.append([name, choice])
    if out.exists() and not out.is_dir():
        raise fail(f"--out {out} is a file; name a directory (table1 writes four files into it)")
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / ".write-test").write_text("")
        (out / ".write-test").unlink()
    except OSError as e:
        raise fail(f"cannot write to --out {out}: {e.strerror or e}") from None
    spec = {"objects": chosen, "methods": list(method_list), "deformations": list(defs), "trials": trials,
            "robot": robot, "perception": perception, "vertices": vertices or None, "views": 15,
            **({"user_objects": imported} if imported else {}), **({"variant": variant} if variant else {})}
    total = len(chosen) * len(defs) * trials * len(method_list)
    settings = settings_for(broker)
    typer.echo(f"table1: {len(chosen)} objects x {len(defs)} deformations x {trials} trials x {len(method_list)} "
               f"methods = {total} trials, {perception}, {robot} "
               f"({'embedded' if settings.eager else service.redact(settings.broker_url)})", err=True)
    t0 = time.monotonic()
    put_user_objects(spec)
    record = run_guarded(lambda: service.run_job("table1", spec, settings, progress=TrialProgress(total)))
    wall = time.monotonic() - t0
    try:
        files = write_outputs(out, record, spec, wall, " ".join(["fmgrasp", "table1", *sys.argv[2:]]))
    except OSError as e:  # after the whole run: say where its results are kept
        raise fail(f"cannot write the table into {out}: {e.strerror or e}; the job's results are stored: "
                   f"`fmgrasp results {record['job_id']}`, and every trial is cached: the same command with another --out "
                   "writes the table without recomputing") from None
    res = record["result"]["outputs"]["results"]["summary"]
    if json_:
        print_json({"job_id": record["job_id"], "wall_s": wall, "table": res["table"], "files": [str(f) for f in files]})
        return
    typer.echo(f"job {record['job_id']}  ({wall / 60:.1f} min wall)")
    for line in table_lines(res["table"], res["paper"]):
        typer.echo(line)
    typer.echo(f"\nwrote {', '.join(str(f) for f in files)}")


def _trial_timings(result: dict) -> list[dict]:
    """Per trial (aligned with the results' labels): seconds and cache hits of its match,
    transfer and evaluate nodes."""
    by_key = {s["key"]: s for s in result["stages"]}
    outputs = result["outputs"]
    rows = []
    for i in range(len(outputs["evaluates"])):
        rows.append({kind: {"seconds": by_key[outputs[f"{kind}s"][i]["key"]]["seconds"],
                            "cache_hit": by_key[outputs[f"{kind}s"][i]["key"]]["cache_hit"]}
                     for kind in ("match", "transfer", "evaluate")})
    return rows


def write_outputs(out: Path, record: dict, spec: dict, wall: float, command: str) -> list[Path]:
    """table1.md (the paper's layout, ours beside the paper's totals), table1.csv (one
    row per trial), table1.json (everything), table1.png (totals per method)."""
    from cli.plots import table1_figure

    result = record["result"]
    res = result["outputs"]["results"]["summary"]
    trials = res["trials"]
    timings = _trial_timings(result)
    errors = [m["summary"] for m in result["outputs"]["match_evals"]]
    machine = f"{platform.node()}, {platform.machine()}, Python {platform.python_version()}"
    for t, tm, err in zip(trials, timings, errors):
        t["seconds"] = tm
        t["map_error"] = err["mean_geodesic_error"]
    doc = {"job_id": record["job_id"], "command": command, "spec": spec, "wall_seconds": wall, "machine": machine,
           "table": res["table"], "paper": res["paper"], "protocol": res["protocol"], "trials": trials}
    paths = [out / f"table1.{ext}" for ext in ("md", "csv", "json", "png")]
    md = [f"# Table I, reproduced by fmgrasp", "",
          f"`{command}` — job `{record['job_id']}` (`fmgrasp view {record['job_id']}` opens every trial), "
          f"{wall / 60:.1f} min wall on {machine}; perception {spec['perception']}, robot {spec['robot']}, "
          f"{spec['trials']} trial{'s' * (spec['trials'] != 1)} per configuration.", "",
          *table_lines(res["table"], res["paper"], markdown=True), "",
          "Lift / Rot. / Shake: % of trials still holding the object after that test (they run in order and stop "
          "at the first drop); Part: % of trials whose two finger contacts lie in the region's footprint.", "",
          "## Trials", "", *[f"- {line}" for line in trial_lines(trials)], ""]
    write_replacing(paths[0], lambda tmp: tmp.write_text("\n".join(md)))

    def write_csv(tmp: Path) -> None:
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["object", "deformation", "method", "trial", "lift", "rotate", "shake", "part", "failure",
                        "grasp_rank", "rejected", "map_error", "grip_width_mm", "slip_shake_mm", "evaluate_s",
                        # evaluate_s of a cached trial is the cache read, not the simulation
                        "evaluate_cached", "trial_key"])
            for t in trials:
                tr = t["transfer"]
                shake_slip = (t.get("slip") or {}).get("shake") or {}
                w.writerow([t["object"], t["deformation"], t["method"], t["trial"], int(t["lift"]), int(t["rotate"]),
                            int(t["shake"]), "" if t["part"] is None else int(t["part"]), t["failure"] or "",
                            "" if tr["chosen"] is None else tr["chosen"], sum(tr["rejections"].values()),
                            "" if t["map_error"] is None else f"{t['map_error']:.4f}", "" if t["grip_width"] is None else f"{1e3 * t['grip_width']:.1f}",
                            "" if shake_slip.get("mm") is None else f"{shake_slip['mm']:.1f}",
                            f"{t['seconds']['evaluate']['seconds']:.2f}", int(t["seconds"]["evaluate"]["cache_hit"]),
                            t["trial_key"]])

    write_replacing(paths[1], write_csv)
    write_replacing(paths[2], lambda tmp: tmp.write_text(json.dumps(doc, indent=1, sort_keys=True)))
    title = f"Table I totals: {spec['perception']} perception, {spec['robot']} robot, {len(trials)} trial{'s' * (len(trials) != 1)}"
    write_replacing(paths[3], lambda tmp: table1_figure(res["table"]["totals"], res["paper"], tmp, title))
    return paths


def register(app: typer.Typer) -> None:
    app.command("table1")(table1)
