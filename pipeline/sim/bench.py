"""Measure scan + mesh on every dataset object and deformation (for reports).

    python -m pipeline.sim.bench [--objects cable teddy] [--deformations 0 1] [--seed 1]

Prints one row per object x deformation: reconstruction error (mean and Hausdorff as %
of the true bbox diagonal), watertightness, genus, vertex count, scan points, Poisson
depth, the share of faces with an angle under 10 deg, views reached, seconds per step
and the mesh's sha256 (same seed, same bytes: rerun to check determinism). It reads
ground truth (the placed true mesh), so it is an evaluation tool, never a stage.
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import sys
import time

from pipeline.mesh import reconstruct, reconstruction_error
from pipeline.scan import scan
from pipeline.sim.transforms import transform_points
from pipeline.types import Mesh

log = logging.getLogger(__name__)

SCAN_STEPS = ("scene", "ik", "render", "backproject", "filter", "downsample", "normals")
MESH_STEPS = ("poisson", "cut", "clean", "fair", "decimate", "improve", "canonical")


def measure(instance, *, seed: int = 1, n_vertices: int = 3000) -> dict:
    """Scan and mesh one ObjectInstance; errors against the placed true mesh."""
    t0 = time.perf_counter()
    s = scan(instance, seed=seed)
    m = reconstruct(s.cloud, n_vertices=n_vertices)
    wall = time.perf_counter() - t0
    true = Mesh(transform_points(s.base_from_object, instance.mesh.vertices), instance.mesh.faces)
    err = reconstruction_error(m.mesh, true)
    return {"scan": s, "mesh": m, "error": err, "wall": wall}


def main(argv=None) -> int:
    from pipeline.objects import N_DEFORMATIONS, OBJECT_NAMES, load_object

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", nargs="*", default=list(OBJECT_NAMES))
    ap.add_argument("--deformations", nargs="*", type=int, default=list(range(N_DEFORMATIONS)))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--vertices", type=int, default=3000)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    head = (f"{'object':8s} {'k':>2s} {'mean%':>6s} {'haus%':>6s} {'haus mm':>7s} {'wt':>3s} "
            f"{'genus':>5s} {'V':>5s} {'pts':>6s} {'d':>2s} {'<10deg':>6s} {'views':>5s} "
            f"{'scan s':>6s} {'mesh s':>6s} {'total':>6s} {'sha256':10s}  steps (s)")
    print(head)
    worst = {"mean": 0.0, "haus": 0.0, "total": 0.0}
    for name in args.objects:
        for k in args.deformations:
            r = measure(load_object(name, k), seed=args.seed, n_vertices=args.vertices)
            s, m, e = r["scan"], r["mesh"], r["error"]
            ts, tm = s.timings["total"], m.timings["total"]
            steps = " ".join(f"{key}={s.timings[key]:.2f}" for key in SCAN_STEPS)
            steps += " | " + " ".join(f"{key}={m.timings[key]:.2f}" for key in MESH_STEPS)
            digest = hashlib.sha256(m.mesh.vertices.tobytes() + m.mesh.faces.tobytes()).hexdigest()
            print(f"{name:8s} {k:2d} {100 * e['mean_frac']:6.2f} {100 * e['hausdorff_frac']:6.2f} "
                  f"{1e3 * e['hausdorff']:7.1f} {'yes' if m.watertight else 'NO':>3s} "
                  f"{str(m.stats['genus']):>5s} {m.mesh.n_vertices:5d} {s.stats['n_points']:6d} "
                  f"{m.stats['depth']:2d} {100 * m.stats['sliver_fraction']:5.1f}% "
                  f"{s.stats['n_reached']:2d}/{s.stats['n_views']:<2d} "
                  f"{ts:6.2f} {tm:6.2f} {ts + tm:6.2f} {digest[:10]}  {steps}", flush=True)
            worst["mean"] = max(worst["mean"], e["mean_frac"])
            worst["haus"] = max(worst["haus"], e["hausdorff_frac"])
            worst["total"] = max(worst["total"], ts + tm)
    print(f"worst: mean {100 * worst['mean']:.2f} % (target <= 1), Hausdorff "
          f"{100 * worst['haus']:.2f} % (target <= 5), scan + mesh {worst['total']:.1f} s "
          "(target <= 20)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
