"""`fmgrasp bench scale`'s own arithmetic (the benchmark itself is a CLI command, not a test)."""

from cli.bench_scale import stage_seconds

LOG = """\
[2026-12-16 12:30:44,233: INFO/MainProcess] Task fmgrasp.scan[57d8-1] received
[2026-12-16 12:30:44,233: INFO/ForkPoolWorker-1] Task fmgrasp.object_mesh[57d83da9-7ac1] succeeded in 6.25s: {'stage': 'object_mesh'}
[2026-12-16 12:30:46,543: INFO/ForkPoolWorker-1] Task fmgrasp.segment[92e3d731] succeeded in 2.5s: {'stage': 'segment'}
[2026-12-16 12:30:46,600: INFO/ForkPoolWorker-1] Task fmgrasp.noop[aa] succeeded in 0.001s: 3
[2026-12-16 12:30:47,000: ERROR/ForkPoolWorker-1] Task fmgrasp.match[bb] raised unexpected: ValueError()
"""


def test_task_seconds_sums_the_stage_tasks_of_every_log(tmp_path):
    a, b = tmp_path / "worker-2-workers-0.log", tmp_path / "worker-2-workers-1.log"
    a.write_text(LOG)
    b.write_text("[x: INFO/ForkPoolWorker-1] Task fmgrasp.evaluate[c-d] succeeded in 1.25s: {}\n")
    assert sum(stage_seconds([a]).values()) == 8.75  # the no-op and the failed task are not the batch's work
    assert sum(stage_seconds([a, b]).values()) == 10.0
    assert stage_seconds([a, b]) == {"object_mesh": 6.25, "segment": 2.5, "evaluate": 1.25}


def test_the_machine_kernels_are_the_work_they_claim():
    import numpy as np
    import pytest

    from pipeline.bench import machine
    from pipeline.errors import UnknownNameError
    from pipeline.geometry import genus

    V, F = machine.torus()
    assert V.shape == (3000, 3) and genus(len(V), F) == 1  # a closed torus
    signed = np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6
    R, r = machine.TORUS_RADII
    assert signed == pytest.approx(2 * np.pi ** 2 * R * r ** 2, rel=0.02)  # wound outward, the torus's volume
    # the stack settles: every box resting on the one below
    heights = machine.box_stack(steps=480)
    rest = machine.BOX_HALF * (2 * np.arange(machine.N_BOXES) + 1)
    assert np.abs(heights - rest).max() < 1e-3
    points, normals = machine.torus_cloud(500)
    R, r = machine.TORUS_RADII
    ring = np.hypot(points[:, 0], points[:, 1]) - R  # distance from the tube's centre circle, in its plane
    assert np.allclose(np.hypot(ring, points[:, 2]), r)  # on the surface
    assert np.allclose(np.linalg.norm(normals, axis=1), 1) and (np.einsum("ij,ij->i", normals, np.column_stack(
        [ring * points[:, 0] / (ring + R), ring * points[:, 1] / (ring + R), points[:, 2]])) > 0).all()  # outward
    with pytest.raises(UnknownNameError, match="valid: basis, bullet, poisson, numpy, python"):
        machine.run_kernel("gpu")


def test_the_blas_line_names_the_kernel_the_environment_pins():
    """`bench machine` and `bench match` print the BLAS kernel beside their figures: an
    OPENBLAS_CORETYPE pin (seen on an AMD EPYC machine: Haswell where OpenBLAS picks
    SkylakeX, fm+bcicp 0.68 against 0.54 s a pair) must show in it."""
    import os
    import platform
    import subprocess
    import sys

    import pytest

    if platform.machine() != "x86_64":
        pytest.skip("the pinned core types are x86_64's")
    script = "from pipeline.bench.machine import blas; print('|'.join(blas()))"
    lines = {}
    for core in ("Sandybridge", "Haswell"):  # AVX and AVX2 kernels: in every DYNAMIC_ARCH x86_64 build
        env = {**os.environ, "OPENBLAS_CORETYPE": core}
        out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=60)
        assert out.returncode == 0, out.stderr
        lines[core] = out.stdout.strip().split("|")
    for core, found in lines.items():
        assert found and all(line.startswith("openblas ") and f" {core}, " in line for line in found), found
