"""`fmgrasp run`: the paper's full job for one object — scan, mesh, segment, region and
plan on the model once; every target deformation x trial scanned and matched; each
method's grasp transferred, re-planned and tested in PyBullet; one results table."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from cli.common import (BrokerOption, JsonOption, NoWaitOption, Perception, Robot, csv_option, fail, param_default,
                        param_option)
from cli.stage_cmds import (DEFAULT_VERTICES, ObjectArg, PerceptionOption, VerticesOption, mesh_spec, region_choice,
                            submit)
from cli.objectref import target_choice, target_deformations
from cli.table1_view import table_lines, trial_lines
from pipeline import objects
from pipeline.evaluate.params import EvaluateParams
from pipeline.match import METHODS
from pipeline.segment import SegmentParams

MethodsOption = Annotated[str, typer.Option("--methods", "-m", help=f"Comma-separated correspondence methods: "
                                                                      f"{', '.join(METHODS)} (fm is the paper's).")]
TrialsOption = Annotated[int, typer.Option("--trials", "-t", min=1, max=100,
                                           help="Trials per target deformation: trial seeds 1..N (placement and scan noise).")]
RobotOption = Annotated[Robot, param_option(EvaluateParams, "robot", "--robot")]


def run(
    name: ObjectArg,
    region: Annotated[Optional[str], typer.Option(
        "--region", help="The region to grasp: a segment index, or a part name (default: the paper's part).")] = None,
    deformations: Annotated[Optional[str], typer.Option(
        "--deformations", "-d", help="Comma-separated target deformations, 1-4 (default: all the object has; "
                                     "0-4 with --target).")] = None,
    target: Annotated[Optional[str], typer.Option(
        "--target", help="Transfer to another object of the kind (a variant, e.g. teddy-b) instead of the "
                         "object's own deformations.")] = None,
    methods: MethodsOption = "fm",
    trials: TrialsOption = 3,
    robot: RobotOption = Robot(param_default(EvaluateParams, "robot")),
    perception: PerceptionOption = Perception.scan,
    vertices: VerticesOption = DEFAULT_VERTICES,
    clusters: Annotated[int, param_option(SegmentParams, "clusters", "--clusters", "-k")] = param_default(SegmentParams, "clusters"),
    broker: BrokerOption = None,
    no_wait: NoWaitOption = False,
    json_: JsonOption = False,
) -> None:
    """Plan on the model's region, transfer to every target and test each grasp in PyBullet
    (Table I's layout: Lift, Rot., Shake, Part per deformation and method).

    Exit code 1 when no trial lifted the object."""
    spec, label = run_spec(name, region, deformations, methods, trials, robot, perception, vertices, clusters,
                           target)
    record = submit("run", spec, label, broker, no_wait, json_)
    if record is not None and not any(t["lift"] for t in record["result"]["outputs"]["results"]["summary"]["trials"]):
        raise typer.Exit(1)


def run_spec(name: str, region: str | None, deformations: str | None, methods: str, trials: int, robot, perception,
             vertices: int, clusters: int, target: str | None = None) -> tuple[dict, str]:
    """(spec, label) of a `run` job, the options checked (bad ones: a message and exit 2)."""
    spec = mesh_spec(name, 1, perception, vertices, None, 15)
    target = target_choice(name, target)
    defs = target_deformations(deformations, name, target)
    method_list = csv_option(methods, METHODS, "method")
    robot, perception = Robot(robot).value, Perception(perception).value
    choice = region_choice(name, region)
    if isinstance(choice, int) and choice >= clusters:
        raise fail(f"--region {choice}: there are {clusters} segments (0-{clusters - 1})")
    spec = {k: v for k, v in spec.items() if k not in ("deformation", "trial")}
    spec |= {"region": choice, "deformations": list(defs), "methods": list(method_list), "trials": trials,
             "robot": robot, "clusters": clusters, **({"target_object": target} if target else {})}
    label = f"run {name}{' -> ' + target if target else ''} region {choice} d{','.join(map(str, defs))} x {trials} trials, {','.join(method_list)} ({robot})"
    return spec, label


def print_run(result: dict) -> None:
    res = result["outputs"]["results"]["summary"]
    region = result["outputs"].get("region")
    trials = res["trials"]
    if region and trials:
        r = region["summary"]
        # the region is the source's (the trials' object is the target's, another with --target)
        source = next((k.split("/")[0] for k in result["outputs"] if k.endswith("/segment")), trials[0]["object"])
        typer.echo(f"{source}: region {r['choice']!r} = segment {r['segment']} ({r['n_vertices']} vertices), "
                   f"robot {trials[0]['robot']}")
    plan = result["outputs"].get("plan")
    if plan:
        why = plan["summary"].get("why_none")
        typer.echo(f"plan: {plan['summary']['n_grasps']} ranked grasps on the region" + (f" ({why})" if why else ""))
    typer.echo("")
    for line in table_lines(res["table"], res["paper"]):
        typer.echo(line)
    typer.echo("")
    for line in trial_lines(trials):
        typer.echo(line)


def register(app: typer.Typer) -> None:
    app.command("run")(run)
