"""`fmgrasp bench ...`: benchmarks that print measured figures (never run in the tests).

`bench match` runs every method cold, in this process, one BLAS thread, on the same
meshes: nothing is cached, both bases are computed inside each timed pair.
"""

from __future__ import annotations

import time
from typing import Annotated, Optional

import numpy as np
import typer

from cli.common import JsonOption, fail, print_json, table
from pipeline import objects

app = typer.Typer(help="Benchmarks that print measured figures.", no_args_is_help=True)


def _csv(value: str | None, valid, kind: str, convert=str) -> tuple:
    if value is None:
        return tuple(valid)
    items = tuple(convert(v.strip()) for v in value.split(",") if v.strip())
    bad = [v for v in items if v not in valid]
    if bad or not items:
        raise fail(f"unknown {kind} {', '.join(map(str, bad)) or '(none given)'}; valid: {', '.join(map(str, valid))}")
    return items


@app.command("match")
def bench_match(
    methods: Annotated[str, typer.Option(help="Comma-separated: fm, cpd, icp, pyfm (pyFM, needs the [bench] extra).")] = "fm,cpd,icp,pyfm",
    refine: Annotated[str, typer.Option(help="FM refinement: zoomout, bcicp or none (pyfm uses ZoomOut).")] = "zoomout",
    vertices: Annotated[int, typer.Option(min=100, max=50_000, help="Vertices of each remeshed shape.")] = 3000,
    objects_: Annotated[Optional[str], typer.Option("--objects", help="Comma-separated objects (default: all).")] = None,
    deformations: Annotated[str, typer.Option(help="Comma-separated target deformations; the source is 0.")] = "1,2,3,4",
    json_: JsonOption = False,
) -> None:
    """Every object x deformation against deformation 0: geodesic error, region accuracy
    per named part, cold wall time per step; totals per method."""
    from threadpoolctl import threadpool_info

    from pipeline.match.benchmark import BENCH_METHODS, format_table, run_benchmark
    from pipeline.match.fm import REFINEMENTS

    method_list = _csv(methods, BENCH_METHODS, "method")
    if refine not in REFINEMENTS:
        raise fail(f"unknown refinement {refine!r}; valid: {', '.join(REFINEMENTS)}")
    names = _csv(objects_, objects.OBJECT_NAMES, "object")
    defs = _csv(deformations, range(objects.N_DEFORMATIONS), "deformation", int)
    if "pyfm" in method_list:
        try:
            import pyFM  # noqa: F401
        except ImportError:
            raise fail("method pyfm needs pyFM: pip install -e '.[bench]'") from None
    blas = sorted({f"{p['internal_api']}:{p['num_threads']}" for p in threadpool_info()})
    typer.echo(f"bench match: {len(names)} objects x {len(defs)} deformations x {len(method_list)} methods, "
               f"{vertices} vertices, threads {', '.join(blas)}", err=True)

    def progress(row):
        typer.echo(f"  {row['object']} d{row['deformation']} {row['method']:<12} error {row['mean_geodesic_error']:.4f} "
                   f"total {row['timings']['total']:.2f} s", err=True)

    t0 = time.perf_counter()
    rows = run_benchmark(methods=method_list, refine=refine, n_vertices=vertices, objects_=names,
                         deformations=defs, progress=progress)
    if json_:
        print_json({"rows": rows, "per_object": per_object(rows), "wall_s": time.perf_counter() - t0})
        return
    typer.echo(format_table(rows))
    typer.echo("")
    summary = per_object(rows)
    method_names = list(dict.fromkeys(r["method"] for r in rows))
    typer.echo("mean geodesic error per object")
    typer.echo(table(["object", *method_names],
                     [[o, *[f"{summary[o][m]['mean_error']:.4f}" for m in method_names]] for o in summary],
                     aligns="l" + "r" * len(method_names)))
    fm = next((m for m in method_names if m.startswith("fm")), None)
    if fm and "pyfm" in method_names:
        t_fm = np.mean([r["timings"]["total"] for r in rows if r["method"] == fm])
        t_py = np.mean([r["timings"]["total"] for r in rows if r["method"] == "pyfm"])
        typer.echo(f"\n{fm} is {t_py / t_fm:.1f}x faster than pyfm per pair ({t_fm:.2f} s vs {t_py:.2f} s, mean)")


def per_object(rows: list[dict]) -> dict:
    """{object: {method: {"mean_error", "min_accuracy", "mean_s"}}}."""
    out: dict = {}
    for r in rows:
        out.setdefault(r["object"], {}).setdefault(r["method"], []).append(r)
    return {
        o: {m: {"mean_error": float(np.mean([r["mean_geodesic_error"] for r in rs])),
                "min_accuracy": float(min(a for r in rs for a in r["region_accuracy"].values())),
                "mean_s": float(np.mean([r["timings"]["total"] for r in rs]))}
            for m, rs in by_m.items()}
        for o, by_m in out.items()
    }
