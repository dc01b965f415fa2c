"""Commands that run pipeline stages as a job: `fmgrasp segments` (more as stages land)."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from cli.common import BrokerOption, JsonOption, print_json, progress, run_guarded, settings_for, table
from cli.objects_cmd import DeformationOption, check_deformation, check_object
from pipeline import objects
from pipeline.segment import DEFAULT_CLUSTERS
from workers import service

ObjectArg = Annotated[str, typer.Argument(help="Object name: cable, teddy, pipe or pliers.")]


def segments(
    name: ObjectArg,
    deformation: DeformationOption = 0,
    clusters: Annotated[int, typer.Option("--clusters", "-k", min=1, max=64, help="k-means clusters (the paper's N_C).")] = DEFAULT_CLUSTERS,
    region: Annotated[Optional[str], typer.Option(
        "--region", help="Region to mark: a segment index, or a part name (default: the paper's part for the object).")] = None,
    seed: Annotated[int, typer.Option(help="k-means seed.")] = 0,
    broker: BrokerOption = None,
    json_: JsonOption = False,
) -> None:
    """Segment an object's mesh with k-means and show which part each segment covers."""
    check_object(name)
    check_deformation(deformation)
    spec = {"object": name, "deformation": deformation, "clusters": clusters, "seed": seed,
            "region": region if region is not None else objects.object_info(name).region_part}
    settings = settings_for(broker)
    typer.echo(f"job: segments {name} d{deformation} ({'embedded' if settings.eager else settings.broker_url})", err=True)
    record = run_guarded(lambda: service.run_job("segments", spec, settings, progress=None if json_ else progress))
    if json_:
        print_json({"job_id": record["job_id"], **record["result"]})
        return
    typer.echo(f"job {record['job_id']}")
    print_result("segments", record["result"])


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


PRINTERS = {"segments": print_segments}


def print_result(kind: str, result: dict) -> None:
    PRINTERS[kind](result)


def register(app: typer.Typer) -> None:
    app.command("segments")(segments)
