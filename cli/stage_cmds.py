"""Commands that run pipeline stages as a job: `fmgrasp scan`, `segments`, `match`.

Options take their defaults, ranges and help from the stages' Params dataclasses, so
the CLI and the stages cannot disagree; a job's every parameter is checked when its
graph is built, before anything runs.
"""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from cli.common import (BrokerOption, JsonOption, Method, NoWaitOption, Perception, Refine, fail, matcher_progress,
                        param_default, param_option, print_json, progress, run_guarded, settings_for, table)
from cli.objectref import part_names, put_user_objects, resolve, target_choice
from pipeline import objects
from pipeline.match import BasisParams
from pipeline.objects import ObjectParams
from pipeline.scan import ScanParams
from pipeline.segment import SegmentParams
from workers import jobspecs, service

ObjectArg = Annotated[str, typer.Argument(metavar="OBJECT", help="Object name: cable, teddy, pipe, pliers, or one "
                                                                  "imported with `fmgrasp objects import`.")]
DeformationOption = Annotated[int, param_option(ObjectParams, "deformation", "--deformation", "-d")]
VerticesOption = Annotated[int, typer.Option(
    "--vertices", min=0, max=200_000,
    help="Vertices of each mesh (the paper's 3000; the decimation target of a scan). "
         "With --perception groundtruth, 0 = the dataset's template mesh as is.")]
PerceptionOption = Annotated[Perception, typer.Option(
    "--perception", help="scan: the wrist camera scans the object and the cloud is meshed (what a robot has); "
                         "groundtruth: the true surface, remeshed.")]
SeedOption = Annotated[Optional[int], param_option(
    ScanParams, "seed", "--seed", help="Trial seed of a target (its placement on the table and the depth noise); "
                                       "the source (deformation 0) is always scanned with seed 0. Default 1. Scans only.")]
ViewsOption = Annotated[int, param_option(ScanParams, "views", "--views")]
DEFAULT_VERTICES = objects.MESH_VERTICES


def mesh_spec(name: str, deformation: int, perception: str, vertices: int, seed: int | None, views: int) -> dict:
    """The shape part of a job spec, checked (exit 2 with a message on bad input)."""
    perception = getattr(perception, "value", perception)
    ref = resolve(name)
    if deformation >= ref.n_deformations:
        raise fail(f"{name} has deformations 0-{ref.n_deformations - 1}, got {deformation}")
    if perception not in jobspecs.PERCEPTIONS:
        raise fail(f"unknown perception {perception!r}; valid: {', '.join(jobspecs.PERCEPTIONS)}")
    if perception == "scan" and vertices == 0:
        raise fail("--vertices 0 (the template mesh) needs --perception groundtruth")
    if 0 < vertices < 100:
        raise fail(f"--vertices must be 0 (the template) or at least 100, got {vertices}")
    if perception == "groundtruth" and seed is not None:
        raise fail("--seed sets a scan's placement and depth noise: it has no effect with --perception groundtruth")
    if deformation == 0 and seed is not None:
        raise fail("--seed is a target's trial seed: deformation 0 is the source, always scanned with seed 0")
    if vertices == 0 and ref.imported:
        raise fail("--vertices 0 (the template mesh) is for the dataset's objects; an imported object is remeshed")
    return {"object": name, "deformation": deformation, "perception": perception,
            "vertices": vertices or None, "trial": 1 if seed is None else seed, "views": views, **ref.spec}


def submit(kind: str, spec: dict, label: str, broker: str | None, no_wait: bool, json_: bool) -> dict | None:
    """Run (or with no_wait, only submit) a job and print its result; returns the final
    record (None when only submitted)."""
    settings = settings_for(broker)
    if no_wait and settings.eager:
        raise fail("--no-wait needs a broker (--broker URL or FMGRASP_BROKER_URL): embedded jobs run in this process")
    typer.echo(f"job: {label} ({'embedded' if settings.eager else service.redact(settings.broker_url)})", err=True)
    put_user_objects(spec)
    with matcher_progress(settings.eager and not json_):  # embedded: the match runs here
        record = run_guarded(lambda: service.run_job(kind, spec, settings, progress=None if json_ else progress,
                                                     wait=not no_wait))
    if no_wait:
        if json_:
            print_json({"job_id": record["job_id"], "status": record["status"]})
        else:
            typer.echo(f"job {record['job_id']} submitted; `fmgrasp status {record['job_id']} --follow` follows it")
        return None
    if json_:
        print_json({"job_id": record["job_id"], **record["result"]})
        return record
    typer.echo(f"job {record['job_id']}")
    print_result(record["result"])
    return record


def _hit(result: dict) -> str:
    return "cache hit" if result["cache_hit"] else "computed"


# --------------------------------------------------------------------------- scan


def scan(
    name: ObjectArg,
    deformation: DeformationOption = 0,
    views: ViewsOption = param_default(ScanParams, "views"),
    seed: SeedOption = None,
    vertices: VerticesOption = DEFAULT_VERTICES,
    broker: BrokerOption = None,
    no_wait: NoWaitOption = False,
    json_: JsonOption = False,
) -> None:
    """Scan an object with the wrist camera and mesh the cloud (Poisson + decimation)."""
    spec = mesh_spec(name, deformation, "scan", vertices, seed, views)
    submit("scan", spec, f"scan {name} d{deformation} seed {spec['trial'] if deformation else 0}",
           broker, no_wait, json_)


def print_scan(result: dict) -> None:
    sc, mesh = result["outputs"]["scan"], result["outputs"]["mesh"]
    s, m = sc["summary"], mesh["summary"]
    err = m["reconstruction_error"]
    typer.echo(f"{s['object']} deformation {s['deformation']}, seed {s['seed']}: scan {_hit(sc)}, mesh {_hit(mesh)}")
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


def region_choice(name: str, region: str | None, *, required: bool = True,
                  option: str = "--region") -> int | str | None:
    """--region as the region stage takes it: an index, or one of the object's part names
    (refused here, before anything runs, if it is neither). Not given: the object's default
    region; an imported object has none, which is an error where a job needs a region
    (`required`) and no region where it does not (`segments`, the command that shows the
    indices to choose from). `option`: how the command takes a region, for that message."""
    ref = resolve(name)
    if region is None:
        if ref.region is None:
            if not required:
                return None
            raise fail(f"{name} is an imported object: choose its region with {option} (a segment index"
                       + (f", or a part: {', '.join(ref.part_names)})" if ref.part_names else ")"))
        return ref.region
    text = region.strip()
    if text.lstrip("+-").isdigit():
        index = int(text)
        if index < 0:
            raise fail(f"--region {region}: a segment index is >= 0")
        return index
    parts = part_names(ref)
    if not parts:
        raise fail(f"--region {text!r}: {name} has no named parts (imported without --labels); give a segment "
                   f"index (`fmgrasp segments {name}` shows them)")
    if text not in parts:
        raise fail(f"unknown part {text!r} of {name}; valid: {', '.join(parts)} (or a segment index)")
    return text


def segments(
    name: ObjectArg,
    deformation: DeformationOption = 0,
    clusters: Annotated[int, param_option(SegmentParams, "clusters", "--clusters", "-k")] = param_default(SegmentParams, "clusters"),
    region: Annotated[Optional[str], typer.Option(
        "--region", help="Region to mark: a segment index, or a part name (default: the paper's part for the object; "
                         "none for an imported one).")] = None,
    kmeans_seed: Annotated[int, param_option(SegmentParams, "seed", "--kmeans-seed")] = param_default(SegmentParams, "seed"),
    perception: PerceptionOption = Perception.scan,
    seed: SeedOption = None,
    vertices: VerticesOption = DEFAULT_VERTICES,
    broker: BrokerOption = None,
    no_wait: NoWaitOption = False,
    json_: JsonOption = False,
) -> None:
    """Segment the mesh a job uses with k-means and show which part each segment covers."""
    spec = mesh_spec(name, deformation, perception, vertices, seed, 15)
    choice = region_choice(name, region, required=False)
    if isinstance(choice, int) and choice >= clusters:
        raise fail(f"--region {choice}: there are {clusters} segments (0-{clusters - 1})")
    spec |= {"clusters": clusters, "seed": kmeans_seed, "region": choice}
    submit("segments", spec, f"segments {name} d{deformation} ({spec['perception']})", broker, no_wait, json_)


def print_segments(result: dict) -> None:
    seg = result["outputs"]["segment"]
    s = seg["summary"]
    region = result["outputs"].get("region")
    chosen = region["summary"]["segment"] if region else None
    typer.echo(f"{s['object']} deformation {s['deformation']}: {s['n_vertices']} vertices ({s['perception']} mesh), "
               f"{s['clusters']} segments, {_hit(seg)}")
    rows = []
    for r in s["segments"]:
        mark = "*" if r["segment"] == chosen else ""
        # largest share first: a job record's JSON comes back with its keys sorted
        top = sorted(r["composition"].items(), key=lambda kv: -kv[1])[:3]
        parts = ", ".join(f"{part} {share:.0%}" for part, share in top)
        rows.append([f"{r['segment']}{mark}", r["vertices"], " ".join(f"{c:+.3f}" for c in r["centroid"]),
                     r["dominant_part"], r["iou"], parts])
    typer.echo(table(["segment", "vertices", "centroid (m)", "dominant part", "IoU", "parts (share of segment)"],
                     rows, aligns="lrllrl"))
    if region:
        typer.echo(f"* region for {region['summary']['choice']!r}: segment {chosen}")


# --------------------------------------------------------------------------- match


def match(
    name: ObjectArg,
    deformation: Annotated[int, typer.Option("--deformation", "-d", min=0, max=objects.N_DEFORMATIONS - 1,
                                             help="Target deformation, 1-4 (the source is 0); 0-4 of --target.")] = 1,
    target: Annotated[Optional[str], typer.Option(
        "--target", help="Match to another object of the kind (a variant, e.g. teddy-b) instead of the object's "
                         "own deformation.")] = None,
    method: Annotated[Method, typer.Option(help="fm (functional maps, the paper's), cpd or icp (baselines).")] = Method.fm,
    refine: Annotated[Optional[Refine], typer.Option(
        help="FM refinement: bcicp (the default, the paper's), zoomout (faster) or none.")] = None,
    perception: PerceptionOption = Perception.scan,
    seed: SeedOption = None,
    vertices: VerticesOption = DEFAULT_VERTICES,
    broker: BrokerOption = None,
    no_wait: NoWaitOption = False,
    json_: JsonOption = False,
) -> None:
    """Match deformation 0 (source) to deformation K (target) and score the map."""
    from pipeline.match import METHODS
    from pipeline.match.fm import REFINEMENTS

    method, refine = method.value, None if refine is None else refine.value
    target = target_choice(name, target)
    if target is None and deformation == 0:
        raise fail("--deformation 0 is the source: a match needs a target deformation 1-4, or --target")
    # the shape checks as for a target (deformation 0 of a --target is a target too)
    spec = {**mesh_spec(name, max(deformation, 1), perception, vertices, seed, 15), "deformation": deformation,
            **({"target_object": target} if target else {})}
    if method not in METHODS:
        raise fail(f"unknown method {method!r}; valid: {', '.join(METHODS)}")
    params = {}
    if refine is not None:
        if method != "fm":
            raise fail("--refine applies to --method fm only")
        if refine not in REFINEMENTS:
            raise fail(f"unknown refinement {refine!r}; valid: {', '.join(REFINEMENTS)}")
        params["refine"] = refine
    spec |= {"method": method, "params": params, "k": param_default(BasisParams, "k")}
    submit("match", spec, f"match {name} d0 -> {target or name} d{deformation} {method} ({spec['perception']})",
           broker, no_wait, json_)


def print_match(result: dict) -> None:
    ev, m = result["outputs"]["match_eval"], result["outputs"]["match"]
    s, p = ev["summary"], m["summary"]
    label = p["method"] + (f"+{p['params']['refine']}" if p["method"] == "fm" else "")
    target = s.get("target", s["object"])
    typer.echo(f"{s['object']} d0 -> {'' if target == s['object'] else target + ' '}d{s['deformation']} "
               f"({s['perception']} meshes, {s['n_vertices'][0]}/{s['n_vertices'][1]} vertices), {label}, {_hit(m)}")
    if s["mean_geodesic_error"] is None:
        typer.echo("mean geodesic error  - (no ground truth: the files do not share a vertex order)")
    else:
        typer.echo(f"mean geodesic error  {s['mean_geodesic_error']:.4f}  (on the source, / sqrt(area))")
    typer.echo("region accuracy      " + ("  ".join(f"{part} {a:.3f}" for part, a in s["region_accuracy"].items())
                                          or "- (no named parts)"))
    bases = [result["outputs"][b]["summary"]["seconds_computed"] for b in ("source_basis", "target_basis")
             if b in result["outputs"]]
    steps = {k: v for k, v in p["timings"].items() if not (k.startswith("basis") and bases)}
    line = ([f"bases {' + '.join(f'{b:.2f}' for b in bases)} (cached per mesh)"] if bases else []) + \
        [f"{k} {v:.2f}" for k, v in steps.items()]
    typer.echo("timings (s)          " + "  ".join(line))


def print_result(result: dict) -> None:
    from cli.run_cmd import print_run

    printers = {"scan": print_scan, "segments": print_segments, "match": print_match, "run": print_run,
                "table1": print_run}
    printers[result["kind"]](result)


def register(app: typer.Typer) -> None:
    app.command("scan")(scan)
    app.command("segments")(segments)
    app.command("match")(match)
