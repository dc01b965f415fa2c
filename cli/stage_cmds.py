"""Commands that run pipeline stages as a job: `fmgrasp segments` (more as stages land)."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from cli.common import (BrokerOption, JsonOption, NoWaitOption, fail, print_json, progress, run_guarded,
                        settings_for, table)
from cli.objects_cmd import DeformationOption, check_deformation, check_object
from pipeline import objects
from pipeline.segment import DEFAULT_CLUSTERS
from workers import service

ObjectArg = Annotated[str, typer.Argument(help="Object name: cable, teddy, pipe or pliers.")]
DEFAULT_VERTICES = 3000  # the paper's mesh size
VerticesOption = Annotated[int, typer.Option(
    "--vertices", min=0, max=200_000,
    help="Vertices of each mesh (the paper's 3000); 0 = the dataset's template mesh as is.")]


def segments(
    name: ObjectArg,
    deformation: DeformationOption = 0,
    clusters: Annotated[int, typer.Option("--clusters", "-k", min=1, max=64, help="k-means clusters (the paper's N_C).")] = DEFAULT_CLUSTERS,
    region: Annotated[Optional[str], typer.Option(
        "--region", help="Region to mark: a segment index, or a part name (default: the paper's part for the object).")] = None,
    seed: Annotated[int, typer.Option(help="k-means seed.")] = 0,
    vertices: VerticesOption = DEFAULT_VERTICES,
    broker: BrokerOption = None,
    no_wait: NoWaitOption = False,
    json_: JsonOption = False,
) -> None:
    """Segment an object's mesh with k-means and show which part each segment covers."""
    check_object(name)
    check_deformation(deformation)
    spec = {"object": name, "deformation": deformation, "clusters": clusters, "seed": seed,
            "vertices": vertices or None,
            "region": region if region is not None else objects.object_info(name).region_part}
    submit("segments", spec, f"segments {name} d{deformation}", broker, no_wait, json_)


def submit(kind: str, spec: dict, label: str, broker: str | None, no_wait: bool, json_: bool) -> None:
    """Run (or with no_wait, only submit) a job and print its result."""
    settings = settings_for(broker)
    if no_wait and settings.eager:
        raise fail("--no-wait needs a broker (--broker URL or FMGRASP_BROKER_URL): embedded jobs run in this process")
    typer.echo(f"job: {label} ({'embedded' if settings.eager else settings.broker_url})", err=True)
    record = run_guarded(lambda: service.run_job(kind, spec, settings, progress=None if json_ else progress,
                                                 wait=not no_wait))
    if no_wait:
        if json_:
            print_json({"job_id": record["job_id"], "status": record["status"]})
        else:
            typer.echo(f"job {record['job_id']} submitted; `fmgrasp status {record['job_id']}` follows it")
        return
    if json_:
        print_json({"job_id": record["job_id"], **record["result"]})
        return
    typer.echo(f"job {record['job_id']}")
    print_result(kind, record["result"])


def print_segments(result: dict) -> None:
    s = result["summary"]
    hit = "cache hit" if result["cache_hit"] else "computed"
    typer.echo(f"{s['object']} deformation {s['deformation']}: {s['n_vertices']} vertices ({s['perception']} mesh), "
               f"{s['clusters']} segments, {hit}")
    rows = []
    for r in s["segments"]:
        mark = "*" if r["segment"] == s["region"] else ""
        parts = ", ".join(f"{part} {share:.0%}" for part, share in list(r["composition"].items())[:3])
        rows.append([f"{r['segment']}{mark}", r["vertices"], " ".join(f"{c:+.3f}" for c in r["centroid"]),
                     r["dominant_part"], r["iou"], parts])
    typer.echo(table(["segment", "vertices", "centroid (m)", "dominant part", "IoU", "parts (share of segment)"],
                     rows, aligns="lrllrl"))
    if s["region"] is not None:
        typer.echo(f"* region for {s['region_request']!r}: segment {s['region']}")


def match(
    name: ObjectArg,
    deformation: Annotated[int, typer.Option("--deformation", "-d", help="Target deformation, 0-4; the source is 0.")] = 1,
    method: Annotated[str, typer.Option(help="fm (functional maps, the paper's), cpd or icp (baselines).")] = "fm",
    refine: Annotated[Optional[str], typer.Option(help="FM refinement: zoomout, bcicp or none (default: zoomout).")] = None,
    vertices: VerticesOption = DEFAULT_VERTICES,
    broker: BrokerOption = None,
    no_wait: NoWaitOption = False,
    json_: JsonOption = False,
) -> None:
    """Match deformation 0 (source) to deformation K (target) and score the map."""
    from pipeline.match import METHODS
    from pipeline.match.fm import REFINEMENTS

    check_object(name)
    check_deformation(deformation)
    if method not in METHODS:
        raise fail(f"unknown method {method!r}; valid: {', '.join(METHODS)}")
    params = {}
    if refine is not None:
        if method != "fm":
            raise fail("--refine applies to --method fm only")
        if refine not in REFINEMENTS:
            raise fail(f"unknown refinement {refine!r}; valid: {', '.join(REFINEMENTS)}")
        params["refine"] = refine
    spec = {"object": name, "deformation": deformation, "method": method, "params": params,
            "vertices": vertices or None}
    submit("match", spec, f"match {name} d0 -> d{deformation} {method}", broker, no_wait, json_)


def print_match(result: dict) -> None:
    s = result["summary"]
    match_stage = next(r for r in result["trace"] if r["stage"] == "match")
    label = s["method"] + (f"+{s['match_params']['refine']}" if s["method"] == "fm" else "")
    hit = "cache hit" if match_stage["cache_hit"] else "computed"
    typer.echo(f"{s['object']} d0 -> d{s['deformation']} ({s['perception']} meshes, "
               f"{s['n_vertices'][0]}/{s['n_vertices'][1]} vertices), {label}, {hit}")
    typer.echo(f"mean geodesic error  {s['mean_geodesic_error']:.4f}  (on the source, / sqrt(area))")
    typer.echo("region accuracy      " + "  ".join(f"{p} {a:.3f}" for p, a in s["region_accuracy"].items()))
    bases = [r["summary"]["seconds_computed"] for r in result["trace"] if r["stage"] == "basis"]
    steps = {k: v for k, v in s["timings"].items() if not (k.startswith("basis") and bases)}
    line = ([f"bases {' + '.join(f'{b:.2f}' for b in bases)} (cached per mesh)"] if bases else []) + \
        [f"{k} {v:.2f}" for k, v in steps.items()]
    typer.echo("timings (s)          " + "  ".join(line))


PRINTERS = {"segments": print_segments, "match": print_match}


def print_result(kind: str, result: dict) -> None:
    PRINTERS[kind](result)


def register(app: typer.Typer) -> None:
    app.command("segments")(segments)
    app.command("match")(match)
