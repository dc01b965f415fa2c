"""`fmgrasp correspond A B`: a correspondence between two of the user's mesh files, the
maps written in the files' vertex order (pipeline.match.files). Runs in this process:
one pair is seconds, and nothing of it is worth caching across machines."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Optional

import typer

from cli.common import (JsonOption, Method, Refine, check_writable, choices, fail, matcher_progress, param_option,
                        print_json, run_guarded, writing)
from pipeline.match import BasisParams
from pipeline.meshio import SUFFIXES

Descriptor = choices("Descriptor", ("wks", "hks"))


def correspond(
    mesh_a: Annotated[Path, typer.Argument(metavar="A", help=f"Source mesh (shape 1): {', '.join(SUFFIXES)}.")],
    mesh_b: Annotated[Path, typer.Argument(metavar="B", help="Target mesh (shape 2), any of the same formats.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="The maps: an .npz with p2p_12, p2p_21, C_12 (fm only), params.")]
    = Path("maps.npz"),
    method: Annotated[Method, typer.Option(help="fm (functional maps), cpd or icp (baselines).")] = Method.fm,
    refine: Annotated[Optional[Refine], typer.Option(
        help="FM refinement: bcicp (the default; also tries a shell-aligned map, for shapes of other proportions), zoomout (faster) or none.")] = None,
    k: Annotated[Optional[int], param_option(BasisParams, "k", "--k",
                                             help="FM: Laplace-Beltrami eigenpairs (default 100).")] = None,
    descriptor: Annotated[Optional[Descriptor], typer.Option(
        help="FM: point descriptor, wks (the paper's, default) or hks.")] = None,
    truth: Annotated[Optional[Path], typer.Option(
        "--truth", help="Ground truth: one matched vertex index of A per vertex of B (text); prints the mean "
                        "geodesic error on A / sqrt(area of A).")] = None,
    one_based: Annotated[bool, typer.Option("--one-based", help="--truth indices start at 1 (Matlab, TOSCA).")]
    = False,
    json_: JsonOption = False,
) -> None:
    """Correspond mesh A to mesh B and write the maps in the files' vertex order.

    p2p_12[i] is the vertex of B matched to vertex i of A, p2p_21[j] the vertex of A
    matched to vertex j of B (0-based). Repairs made to either file (merged duplicates,
    dropped debris, winding, simplification of large meshes) are printed; a file that
    cannot be matched safely is refused with exit 2."""
    from pipeline.match import files

    if out.is_dir():
        raise fail(f"--out {out} is a directory; name a .npz file")
    if out.suffix.lower() != ".npz":
        raise fail(f"--out must end in .npz, got {out.name!r}")
    if one_based and truth is None:
        raise fail("--one-based says how --truth counts; pass --truth FILE with it")
    method = Method(method).value
    params = {}
    if method == "fm":
        params |= {name: value for name, value in (("refine", refine and Refine(refine).value), ("k", k),
                                                   ("descriptor", descriptor and Descriptor(descriptor).value))
                   if value is not None}
    elif refine is not None or k is not None or descriptor is not None:
        raise fail("--refine, --k and --descriptor are options of --method fm")
    check_writable(out)  # a typo in --out costs an exit now, not after the match (--truth: below)
    from pipeline.meshio import existing_file

    for option, path in (("", mesh_a), ("", mesh_b), ("--truth", truth)):
        if path is not None:  # before the "matching" line, not under it
            run_guarded(lambda: existing_file(path, option))
    from workers.threads import match_threads

    threads = run_guarded(match_threads)
    t = time.perf_counter()  # "seconds": reading, repairs and the match, as before the checks moved
    with matcher_progress(not json_):
        if not json_:
            typer.echo(f"matching {mesh_a.name} -> {mesh_b.name} ({method}) ...", err=True)
        shape_1, shape_2 = run_guarded(lambda: files.read_files(mesh_a, mesh_b))
        truth_21 = None
        if truth is not None:
            truth_21 = run_guarded(lambda: files.read_truth(truth, len(shape_2.file_vertices),
                                                            len(shape_1.file_vertices), one_based))
        result = run_guarded(lambda: files.correspond_shapes(shape_1, shape_2, method, threads=threads, **params))
        seconds = time.perf_counter() - t
    error, scored = None, None
    if truth_21 is not None:
        t = time.perf_counter()
        error = run_guarded(lambda: files.truth_error(result, truth_21))
        scored = time.perf_counter() - t
    writing(out, result.save)
    doc = {"out": str(out), "method": result.method, "n_vertices": [len(result.p2p_12), len(result.p2p_21)],
           "seconds": seconds, "notes": {"A": list(result.notes_1), "B": list(result.notes_2)},
           "mean_geodesic_error": error, "truth_seconds": scored, "params": result.params,
           "timings": {step: round(float(v), 4) for step, v in result.timings.items()}}
    if json_:
        print_json(doc)
        return
    typer.echo(f"{result.method}: {mesh_a.name} ({len(result.p2p_12)} vertices) -> {mesh_b.name} "
               f"({len(result.p2p_21)} vertices) in {seconds:.2f} s; wrote {out}")
    if error is not None:
        typer.echo(f"mean geodesic error on A / sqrt(area): {error:.4f} (scored in {scored:.2f} s)")


def register(app: typer.Typer) -> None:
    app.command("correspond")(correspond)
