"""Commands that run pipeline stages as a job: `fmgrasp scan`, `segments`, `match`."""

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
    help="Vertices of each mesh (the paper's 3000; the decimation target of a scan). "
         "With --perception groundtruth, 0 = the dataset's template mesh as is.")]
PerceptionOption = Annotated[str, typer.Option(
    "--perception", help="scan: the wrist camera scans the object and the cloud is meshed (what a robot has); "
                         "groundtruth: the true surface, remeshed.")]
SeedOption = Annotated[Optional[int], typer.Option(
    "--seed", min=0, help="Trial seed of a target (its placement on the table and the depth noise); "
                          "the source (deformation 0) is scanned with seed 0. Default 1. Scans only.")]
ViewsOption = Annotated[int, typer.Option("--views", min=1, max=15, help="Scan viewpoints (the paper's 15).")]


def _mesh_spec(name: str, deformation: int, perception: str, vertices: int, seed: int | None, views: int) -> dict:
    check_object(name)
    check_deformation(deformation)
    if perception not in service.PERCEPTIONS:
        raise fail(f"unknown perception {perception!r}; valid: {', '.join(service.PERCEPTIONS)}")
    if perception == "scan" and vertices == 0:
        raise fail("--vertices 0 (the template mesh) needs --perception groundtruth")
    if perception == "groundtruth" and seed is not None:
        raise fail("--seed sets a scan's placement and depth noise: it has no effect with --perception groundtruth")
    return {"object": name, "deformation": deformation, "perception": perception,
            "vertices": vertices or None, "trial": 1 if seed is None else seed, "views": views}


def submit(kind: str, spec: dict, label: str, broker: str | None, no_wait: bool, json_: bool) -> None:
    """Run (or with no_wait, only submit) a job and print its result."""
    settings = settings_for(broker)
    if no_wait and settings.eager:
        raise fail("--no-wait needs a broker (--broker URL or FMGRASP_BROKER_URL): embedded jobs run in this process")
    typer.echo(f"job: {label} ({'embedded' if settings.eager else service.redact(settings.broker_url)})", err=True)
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


def _hit(result: dict) -> str:
    return "cache hit" if result["cache_hit"] else "computed"


def _stage(result: dict, name: str) -> dict | None:
    return next((r for r in [*result["trace"], result] if r["stage"] == name), None)


# --------------------------------------------------------------------------- scan


def scan(
    name: ObjectArg,
    deformation: DeformationOption = 0,
    views: ViewsOption = 15,
    seed: SeedOption = None,
    vertices: VerticesOption = DEFAULT_VERTICES,
    broker: BrokerOption = None,
    no_wait: NoWaitOption = False,
    json_: JsonOption = False,
) -> None:
    """Scan an object with the wrist camera and mesh the cloud (Poisson + decimation)."""
    spec = _mesh_spec(name, deformation, "scan", vertices, seed, views)
    submit("scan", spec, f"scan {name} d{deformation} seed {spec['trial'] if deformation else 0}",
           broker, no_wait, json_)


def print_scan(result: dict) -> None:
    sc, m = _stage(result, "scan"), result["summary"]
    s = sc["summary"]
    err = m["reconstruction_error"]
    typer.echo(f"{s['object']} deformation {s['deformation']}, seed {s['seed']}: scan {_hit(sc)}, mesh {_hit(result)}")
    typer.echo(f"views reached        {s['stats']['n_reached']}/{s['stats']['n_views']}")
    for u in s["unreachable"]:
        typer.echo(f"  view {u['view']} unreachable: {u['reason']}")
    typer.echo(f"cloud                {s['n_points']} points ({s['stats']['n_raw']} depth returns)")
    typer.echo(f"mesh                 {m['n_vertices']} vertices, {m['n_faces']} faces, "
               f"{'watertight' if m['watertight'] else 'NOT watertight'}, genus {m['stats'].get('genus')}, "
               f"Poisson depth {m['stats'].get('depth')}")
    typer.echo(f"reconstruction error mean {100 * err['mean_frac']:.2f} %, Hausdorff {100 * err['hausdorff_frac']:.2f} % "
               f"of the bbox diagonal ({1000 * err['mean']:.2f} / {1000 * err['hausdorff']:.1f} mm)")
    for label, timings in (("scan", s["timings"]), ("mesh", m["timings"])):
        typer.echo(f"{label + ' timings (s)':<21}" + "  ".join(f"{k} {v:.2f}" for k, v in timings))


# --------------------------------------------------------------------------- segments


def segments(
    name: ObjectArg,
    deformation: DeformationOption = 0,
    clusters: Annotated[int, typer.Option("--clusters", "-k", min=1, max=64, help="k-means clusters (the paper's N_C).")] = DEFAULT_CLUSTERS,
    region: Annotated[Optional[str], typer.Option(
        "--region", help="Region to mark: a segment index, or a part name (default: the paper's part for the object).")] = None,
    kmeans_seed: Annotated[int, typer.Option(help="k-means seed.")] = 0,
    perception: PerceptionOption = "scan",
    seed: SeedOption = None,
    vertices: VerticesOption = DEFAULT_VERTICES,
    broker: BrokerOption = None,
    no_wait: NoWaitOption = False,
    json_: JsonOption = False,
) -> None:
    """Segment the mesh a job uses with k-means and show which part each segment covers."""
    spec = _mesh_spec(name, deformation, perception, vertices, seed, 15)
    spec |= {"clusters": clusters, "seed": kmeans_seed,
             "region": region if region is not None else objects.object_info(name).region_part}
    submit("segments", spec, f"segments {name} d{deformation} ({perception})", broker, no_wait, json_)


def print_segments(result: dict) -> None:
    s = result["summary"]
    typer.echo(f"{s['object']} deformation {s['deformation']}: {s['n_vertices']} vertices ({s['perception']} mesh), "
               f"{s['clusters']} segments, {_hit(result)}")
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


# --------------------------------------------------------------------------- match


def match(
    name: ObjectArg,
    deformation: Annotated[int, typer.Option("--deformation", "-d", help="Target deformation, 0-4; the source is 0.")] = 1,
    method: Annotated[str, typer.Option(help="fm (functional maps, the paper's), cpd or icp (baselines).")] = "fm",
    refine: Annotated[Optional[str], typer.Option(
        help="FM refinement: bcicp (the default, the paper's), zoomout (faster) or none.")] = None,
    perception: PerceptionOption = "scan",
    seed: SeedOption = None,
    vertices: VerticesOption = DEFAULT_VERTICES,
    broker: BrokerOption = None,
    no_wait: NoWaitOption = False,
    json_: JsonOption = False,
) -> None:
    """Match deformation 0 (source) to deformation K (target) and score the map."""
    from pipeline.match import METHODS
    from pipeline.match.fm import REFINEMENTS

    spec = _mesh_spec(name, deformation, perception, vertices, seed, 15)
    if method not in METHODS:
        raise fail(f"unknown method {method!r}; valid: {', '.join(METHODS)}")
    params = {}
    if refine is not None:
        if method != "fm":
            raise fail("--refine applies to --method fm only")
        if refine not in REFINEMENTS:
            raise fail(f"unknown refinement {refine!r}; valid: {', '.join(REFINEMENTS)}")
        params["refine"] = refine
    spec |= {"method": method, "params": params}
    submit("match", spec, f"match {name} d0 -> d{deformation} {method} ({perception})", broker, no_wait, json_)


def print_match(result: dict) -> None:
    s = result["summary"]
    label = s["method"] + (f"+{s['match_params']['refine']}" if s["method"] == "fm" else "")
    typer.echo(f"{s['object']} d0 -> d{s['deformation']} ({s['perception']} meshes, "
               f"{s['n_vertices'][0]}/{s['n_vertices'][1]} vertices), {label}, {_hit(_stage(result, 'match'))}")
    typer.echo(f"mean geodesic error  {s['mean_geodesic_error']:.4f}  (on the source, / sqrt(area))")
    typer.echo("region accuracy      " + "  ".join(f"{p} {a:.3f}" for p, a in s["region_accuracy"].items()))
    bases = [r["summary"]["seconds_computed"] for r in result["trace"] if r["stage"] == "basis"]
    steps = {k: v for k, v in s["timings"].items() if not (k.startswith("basis") and bases)}
    line = ([f"bases {' + '.join(f'{b:.2f}' for b in bases)} (cached per mesh)"] if bases else []) + \
        [f"{k} {v:.2f}" for k, v in steps.items()]
    typer.echo("timings (s)          " + "  ".join(line))


PRINTERS = {"scan": print_scan, "segments": print_segments, "match": print_match}


def print_result(kind: str, result: dict) -> None:
    PRINTERS[kind](result)


def register(app: typer.Typer) -> None:
    app.command("scan")(scan)
    app.command("segments")(segments)
    app.command("match")(match)
