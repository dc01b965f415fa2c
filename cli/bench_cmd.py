"""`fmgrasp bench ...`: benchmarks that print measured figures (never run in the tests).

`bench match` runs every method cold, in this process, one BLAS thread, on the same
meshes: nothing is cached, both bases are computed inside each timed pair.
"""

from __future__ import annotations

import functools
import os
import time
from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import typer

from cli.bench_scale import bench_scale
from cli.common import JsonOption, check_writable, csv_option, fail, print_json, table, writing
from pipeline import objects

app = typer.Typer(help="Benchmarks that print measured figures.", no_args_is_help=True)
app.command("scale")(bench_scale)


@app.command("match")
def bench_match(
    methods: Annotated[str, typer.Option(help="Comma-separated: fm, cpd, icp, pyfm (pyFM, needs the \\[bench] extra).")] = "fm,cpd,icp,pyfm",
    refine: Annotated[str, typer.Option(
        help="Comma-separated FM refinements, each a method row: bcicp, zoomout, none "
             "(pyfm always uses its ZoomOut, so fm+zoomout is the like-for-like speed comparison).")] = "bcicp,zoomout",
    vertices: Annotated[int, typer.Option(min=0, max=200_000, help="Vertices of each remeshed shape (at least "
                                                                   "100; the range is every command's).")] = 3000,
    objects_: Annotated[Optional[str], typer.Option("--objects", help="Comma-separated objects (default: all).")] = None,
    deformations: Annotated[Optional[str], typer.Option(
        help="Comma-separated target deformations; the source is 0 (default 1-4; 0-4 with --targets variants).")]
    = None,
    targets: Annotated[str, typer.Option(
        help="deformations: each object's own deformations; variants: the object's model against its variants "
             "(other proportions, the same template) in each deformation.")] = "deformations",
    perception: Annotated[str, typer.Option(
        help="scan: scanned and meshed shapes (from the cache; scanning is not timed); "
             "groundtruth: the true surfaces, remeshed independently.")] = "scan",
    plot: Annotated[Optional[Path], typer.Option(help="Also write a PNG of the results (error per object, "
                                                       "seconds per pair).")] = None,
    threads: Annotated[int, typer.Option(min=1, max=64, help="Threads of each fm match (its two bases, restarts "
                                                              "and shell candidates at once; the same maps). 1 "
                                                              "times it as pyFM runs, in one thread.")] = 1,
    json_: JsonOption = False,
) -> None:
    """Every object x deformation against deformation 0: geodesic error, region accuracy
    per named part, cold wall time per step; totals per method.

    On scanned meshes a pair whose target's topology the scan changed (the closed pliers'
    touching handles bridged into a handle) is reported separately: no intrinsic map
    survives a topology change intact."""
    from pipeline.bench.machine import blas as machine_blas
    from pipeline.bench.match import BENCH_METHODS, format_table, method_totals, run_benchmark
    from pipeline.match.fm import REFINEMENTS

    method_list = csv_option(methods, BENCH_METHODS, "method")
    if perception not in ("scan", "groundtruth"):
        raise fail(f"unknown perception {perception!r}; valid: scan, groundtruth")
    refines = csv_option(refine, REFINEMENTS, "refinement")
    if vertices < 100:
        raise fail(f"--vertices must be at least 100 here (every shape is remeshed), got {vertices}")
    if targets not in ("deformations", "variants"):
        raise fail(f"unknown --targets {targets!r}; valid: deformations, variants")
    if plot is not None:
        if plot.suffix.lower() != ".png":
            raise fail(f"--plot must end in .png, got {plot.name!r}")
        check_writable(plot)  # before the benchmark, not after it
    variants = targets == "variants"
    names = csv_option(objects_, objects.OBJECT_NAMES, "object")
    if variants:  # every variant of the chosen objects, each against its base's model
        names = tuple(v for v in objects.VARIANT_NAMES if objects.base_object(v) in names)
    if deformations is None:  # a variant's own deformation 0 is a target too
        deformations = "0,1,2,3,4" if variants else "1,2,3,4"
    defs = csv_option(deformations, range(objects.N_DEFORMATIONS), "deformation", int)
    if 0 in defs and not variants:
        raise fail("deformation 0 is the source: its own targets are 1-4 (0 is a target with --targets variants)")
    if "pyfm" in method_list:
        try:
            import pyFM  # noqa: F401
        except ImportError:
            raise fail("method pyfm needs pyFM: pip install -e '.[bench]'") from None
    blas = machine_blas()  # read once: the header and --json say the same
    n_rows = len(method_list) + ("fm" in method_list) * (len(refines) - 1)  # fm once per refinement
    typer.echo(f"bench match: {len(names)} objects x {len(defs)} deformations x {n_rows} method rows, "
               f"{vertices} vertices, BLAS {'; '.join(blas)}, fm threads {threads}", err=True)

    def progress(row):
        typer.echo(f"  {row['object']} d{row['deformation']} {row['method']:<12} error {row['mean_geodesic_error']:.4f} "
                   f"total {row['timings']['total']:.2f} s", err=True)

    changed = set()
    if perception == "scan":
        from workers.bench import scanned_pair

        def make_pair(name, k, n):
            typer.echo(f"  meshes {name} d0/d{k} (scan, cached)", err=True)
            pair, topology_changed = scanned_pair(name, k, n)
            if topology_changed:
                changed.add((name, k))
            return pair
    elif variants:
        from pipeline.bench.variants import variant_pair as make_pair
    else:
        from pipeline.bench.match import dataset_pair as make_pair
    # the same meshes for every refinement, made once (not part of the timed matching)
    pair_fn = functools.cache(make_pair)

    t0 = time.perf_counter()
    rows = []
    for i, r in enumerate(refines):  # every method once; fm once per refinement
        methods_now = method_list if i == 0 else tuple(m for m in method_list if m == "fm")
        if methods_now:
            rows += run_benchmark(methods=methods_now, refine=r, n_vertices=vertices, objects_=names,
                                  deformations=defs, progress=progress, pair_fn=pair_fn, threads=threads)
    for r in rows:
        r["perception"] = perception
        r["topology_changed"] = (r["object"], r["deformation"]) in changed
    kept = [r for r in rows if not r["topology_changed"]]
    if plot is not None:
        from cli.plots import match_figure

        title = (f"{perception} meshes, {vertices} vertices, "
                 + (f"variants d{','.join(map(str, defs))} vs the base's d0" if variants
                    else f"deformations {','.join(map(str, defs))} vs 0"))
        writing(plot, lambda tmp: match_figure(per_object(kept), kept, tmp, title))
        typer.echo(f"wrote {plot}", err=True)
    if json_:
        print_json({"rows": rows, "totals": method_totals(kept), "per_object": per_object(kept),
                    "wall_s": time.perf_counter() - t0, "blas": blas})
        return
    typer.echo(format_table(kept))
    if changed:
        typer.echo("\npairs whose target the scan changed in topology (reported apart, not in the totals above):")
        typer.echo(format_table([r for r in rows if r["topology_changed"]]))
    typer.echo("")
    summary = per_object(kept)
    method_names = list(dict.fromkeys(r["method"] for r in rows))
    typer.echo("mean geodesic error per object")
    typer.echo(table(["object", *method_names],
                     [[o, *[f"{summary[o][m]['mean_error']:.4f}" for m in method_names]] for o in summary],
                     aligns="l" + "r" * len(method_names)))
    fm = "fm+zoomout" if "fm+zoomout" in method_names else next((m for m in method_names if m.startswith("fm")), None)
    if fm and "pyfm" in method_names:
        s_fm = [r["timings"]["total"] for r in kept if r["method"] == fm]
        s_py = [r["timings"]["total"] for r in kept if r["method"] == "pyfm"]
        t_fm, t_py = np.mean(s_fm), np.mean(s_py)
        m_fm, m_py = np.median(s_fm), np.median(s_py)
        typer.echo(f"\n{fm} is {t_py / t_fm:.1f}x faster than pyfm per pair ({t_fm:.2f} s vs {t_py:.2f} s, mean; "
                   f"{m_py / m_fm:.1f}x on the median, {m_fm:.2f} s vs {m_py:.2f} s)")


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


@app.command("scan")
def bench_scan(
    objects_: Annotated[Optional[str], typer.Option("--objects", help="Comma-separated objects (default: all).")] = None,
    deformations: Annotated[str, typer.Option(help="Comma-separated deformations.")] = "0,1,2,3,4",
    seed: Annotated[int, typer.Option(min=0, help="Trial seed (placement and depth noise).")] = 1,
    vertices: Annotated[int, typer.Option(min=0, max=200_000, help="Decimation target (at least 100; the range "
                                                                   "is every command's).")] = 3000,
    json_: JsonOption = False,
) -> None:
    """Scan (15 views) and mesh every object x deformation cold: reconstruction error
    (mean and Hausdorff, % of the bbox diagonal), watertightness, genus, vertices, seconds
    per step, and the mesh's digest (rerun: the same bytes)."""
    from pipeline.bench.scan import MESH_STEPS, SCAN_STEPS, measure
    from workers.bench import true_genus

    if vertices < 100:
        raise fail(f"--vertices must be at least 100 here (every shape is remeshed), got {vertices}")
    names = csv_option(objects_, objects.OBJECT_NAMES, "object")
    defs = csv_option(deformations, range(objects.N_DEFORMATIONS), "deformation", int)
    rows = []
    for name in names:
        for k in defs:
            typer.echo(f"  {name} d{k}", err=True)
            r = measure(objects.load_object(name, k), seed=seed, n_vertices=vertices)
            s, m, e = r["scan"], r["mesh"], r["error"]
            rows.append({
                "object": name, "deformation": k, "seed": seed,
                "mean_pct": 100 * e["mean_frac"], "hausdorff_pct": 100 * e["hausdorff_frac"],
                "watertight": bool(m.watertight), "genus": m.stats["genus"], "true_genus": true_genus(name),
                "vertices": m.mesh.n_vertices, "points": s.stats["n_points"],
                "views": f"{s.stats['n_reached']}/{s.stats['n_views']}",
                "scan_s": s.timings["total"], "mesh_s": m.timings["total"],
                "scan_steps": {k2: s.timings[k2] for k2 in SCAN_STEPS},
                "mesh_steps": {k2: m.timings[k2] for k2 in MESH_STEPS},
                "mesh_sha256": r["mesh_sha256"],
            })
    if json_:
        print_json(rows)
        return
    typer.echo(table(
        ["object", "d", "mean %", "Hausdorff %", "watertight", "genus (true)", "vertices", "points", "views",
         "scan s", "mesh s", "total s", "sha256"],
        [[r["object"], r["deformation"], f"{r['mean_pct']:.2f}", f"{r['hausdorff_pct']:.2f}",
          "yes" if r["watertight"] else "NO", f"{r['genus']} ({r['true_genus']})", r["vertices"], r["points"],
          r["views"], f"{r['scan_s']:.2f}", f"{r['mesh_s']:.2f}", f"{r['scan_s'] + r['mesh_s']:.2f}",
          r["mesh_sha256"][:12]] for r in rows],
        aligns="lrrrlrrrrrrrl"))
    steps = {k2: np.mean([r["scan_steps"][k2] for r in rows]) for k2 in SCAN_STEPS}
    steps |= {k2: np.mean([r["mesh_steps"][k2] for r in rows]) for k2 in MESH_STEPS}
    typer.echo("\nmean seconds per step: " + "  ".join(f"{k2} {v:.2f}" for k2, v in steps.items()))
    typer.echo(f"worst: mean {max(r['mean_pct'] for r in rows):.2f} % (target <= 1), Hausdorff "
               f"{max(r['hausdorff_pct'] for r in rows):.2f} % (target <= 5), scan + mesh "
               f"{max(r['scan_s'] + r['mesh_s'] for r in rows):.1f} s (target <= 20)")


@app.command("grasp")
def bench_grasp(
    objects_: Annotated[Optional[str], typer.Option("--objects", help="Comma-separated objects (default: all).")] = None,
    seeds: Annotated[str, typer.Option(help="Comma-separated trial seeds: each scans and places the model anew.")] = "1,2,3",
    robots: Annotated[str, typer.Option(help="Comma-separated robot modes: floating, arm.")] = "floating,arm",
    perception: Annotated[str, typer.Option(help="scan or groundtruth (the model's mesh).")] = "scan",
    json_: JsonOption = False,
) -> None:
    """Planner sanity without transfer: on each object's paper region, the model's best
    feasible grasp tested on the model itself (lift, rotate, shake, part), in each robot
    mode, twice (the runs must agree); the planner's own cold time per mesh."""
    from pipeline.bench.grasp import self_trials
    from pipeline.evaluate.outcome import ROBOTS
    from pipeline.grasp import GraspSet
    from pipeline.plan import plan_grasps
    from pipeline.sim.body import ConvexParts
    from workers.bench import model_branch

    names = csv_option(objects_, objects.OBJECT_NAMES, "object")
    seed_list = csv_option(seeds, range(0, 1000), "seed", int)
    robot_list = csv_option(robots, ROBOTS, "robot")
    if perception not in ("scan", "groundtruth"):
        raise fail(f"unknown perception {perception!r}; valid: scan, groundtruth")
    rows = []
    for name in names:
        part = objects.object_info(name).region_part
        for seed in seed_list:
            typer.echo(f"  {name} seed {seed} ({part})", err=True)
            b = model_branch(name, part, seed=seed, perception=perception)
            m = b["mesh"]
            V, F, region = m.arrays["vertices"], m.arrays["faces"], b["region"].arrays["mask"]
            t0 = time.perf_counter()
            plan_grasps(V, F, region)  # cold, in this process: the planner's own time
            plan_s = time.perf_counter() - t0
            grasps = GraspSet.from_arrays(b["plan"].arrays)
            for r in self_trials(V, F, region, grasps, m.arrays["gt_template_index"], objects.load_object(name, 0),
                                 m.arrays["base_from_mesh"], m.arrays["base_from_object"],
                                 ConvexParts.from_arrays(b["convex_parts"].arrays), robots=robot_list,
                                 density=objects.object_info(name).density):
                rows.append({"object": name, "part": part, "seed": seed, "grasps": len(grasps), "plan_s": plan_s, **r})
                typer.echo(f"    {r['robot']:<8} grasp {r['rank']}: lift {r['lift']} rotate {r['rotate']} shake "
                           f"{r['shake']} part {r['part']} ({max(r['wall_s']):.2f} s)", err=True)
    if json_:
        print_json(rows)
        return
    typer.echo(table(
        ["object", "seed", "robot", "grasps", "plan s", "used", "lift", "rot.", "shake", "part", "trial s", "same",
         "failure"],
        [[r["object"], r["seed"], r["robot"], r["grasps"], f"{r['plan_s']:.2f}", "-" if r["rank"] is None else r["rank"],
          *["yes" if r[t] else "no" for t in ("lift", "rotate", "shake")], "-" if r["part"] is None else
          ("yes" if r["part"] else "no"), f"{max(r['wall_s']):.2f}", "yes" if r["identical"] else "NO",
          r["failure"] or ""] for r in rows], aligns="lrlrrrllllrll"))
    typer.echo("")
    for robot in robot_list:
        rs = [r for r in rows if r["robot"] == robot]
        passed = sum(r["shake"] for r in rs)
        typer.echo(f"{robot:<8}: {passed}/{len(rs)} pass lift, rotate and shake ({100 * passed / len(rs):.0f} %, "
                   f"target >= 90 %); part {sum(bool(r['part']) for r in rs)}/{len(rs)}; trial wall max "
                   f"{max(max(r['wall_s']) for r in rs):.2f} s, mean {np.mean([np.mean(r['wall_s']) for r in rs]):.2f} s "
                   f"(target <= {10 if robot == 'arm' else 2} s); identical reruns {sum(r['identical'] for r in rs)}/{len(rs)}")
    typer.echo(f"planner: max {max(r['plan_s'] for r in rows):.2f} s per 3000-vertex mesh (target <= 2 s)")


def _kernel_in_child(name: str, start, out) -> None:
    from workers.threads import one_thread

    one_thread()
    from pipeline.bench.machine import run_kernel

    start.wait()  # every process imported and ready: the timed parts overlap
    out.put(run_kernel(name))


def _kernel_seconds(name: str, processes: int) -> list[float]:
    """Each process's seconds for kernel `name`, `processes` of them started together
    (fresh processes: nothing warm from an earlier kernel)."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    out, start = ctx.Queue(), ctx.Barrier(processes)
    procs = [ctx.Process(target=_kernel_in_child, args=(name, start, out)) for _ in range(processes)]
    for p in procs:
        p.start()
    seconds = [out.get(timeout=600) for _ in procs]
    for p in procs:
        p.join()
    return seconds


@app.command("machine")
def bench_machine(
    kernels: Annotated[Optional[str], typer.Option(
        "--kernels", help="Comma-separated: basis, bullet, poisson, numpy, python (default: all).")] = None,
    processes: Annotated[int, typer.Option("--processes", min=1, max=64,
                                           help="Also run each kernel in this many processes at once.")] = 2,
    repeats: Annotated[int, typer.Option("--repeats", min=1, max=100,
                                         help="Rounds of (one process, then several at once) per kernel; the "
                                              "medians are printed (these machines are noisy).")] = 3,
    json_: JsonOption = False,
) -> None:
    """This machine's speed on fixed reference work (five 3000-vertex bases, 3000 Bullet
    steps at the protocol's settings, a Poisson reconstruction, numpy matrix products, a
    Python loop), in one process and in several at once: print it beside any benchmark
    figure so that figures from different machines can be compared, and read `bench
    scale`'s ratio against the machine's own ceiling for the same kind of work."""
    from pipeline.bench.machine import KERNELS, blas

    names = csv_option(kernels, KERNELS, "kernel")
    rows = []
    for name in names:
        typer.echo(f"  {name}: {repeats} x (1 process, then {processes} at once)", err=True)
        ones, manys, ratios = [], [], []
        for _ in range(repeats):  # interleaved, so that a slow spell of the machine hits both
            one = _kernel_seconds(name, 1)[0]
            many = max(_kernel_seconds(name, processes)) if processes > 1 else one
            ones.append(one)
            manys.append(many)
            ratios.append(processes * one / many)
        rows.append({"kernel": name, "processes": processes, "seconds_1": ones, f"seconds_{processes}": manys,
                     "throughput_ratio": ratios, "median_ratio": float(np.median(ratios))})
    if json_:
        print_json({"cores": os.cpu_count(), "blas": blas(), "repeats": repeats, "rows": rows})
        return
    typer.echo(table(["kernel", "1 process s", f"{processes} at once s", f"throughput x{processes} procs", "range"],
                     [[r["kernel"], f"{np.median(r['seconds_1']):.2f}", f"{np.median(r[f'seconds_{processes}']):.2f}",
                       f"{r['median_ratio']:.2f}", f"{min(r['throughput_ratio']):.2f}-{max(r['throughput_ratio']):.2f}"]
                      for r in rows], aligns="lrrrr"))
    typer.echo(f"{os.cpu_count()} cores; BLAS {'; '.join(blas())}; medians of {repeats} rounds; the throughput "
               "ratio is the ceiling `bench scale` can reach on that kind of work")
