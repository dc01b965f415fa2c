"""Importing `pipeline` has no side effects: no PyBullet, no redirected file descriptors.

Each check runs in a fresh interpreter, since this test process has long since imported
everything.
"""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BANNER = "pybullet build time"


def _run(code: str) -> subprocess.CompletedProcess:
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return out


def test_importing_the_mesh_stage_loads_no_pybullet():
    out = _run("import pipeline.mesh, sys; print('pybullet' in sys.modules)")
    assert out.stdout.split() == ["False"]


def test_importing_every_pipeline_module_touches_no_descriptor_and_loads_no_pybullet():
    """All of pipeline/ (and the sim package's lazy names) imported with os.dup/dup2
    recorded: neither is called, pybullet stays unloaded, nothing reaches stderr."""
    out = _run(
        "import os, sys, pkgutil, importlib\n"
        "calls = []\n"
        "for name in ('dup', 'dup2'):\n"
        "    real = getattr(os, name)\n"
        "    setattr(os, name, lambda *a, _real=real, _n=name: (calls.append(_n), _real(*a))[1])\n"
        "import pipeline\n"
        "names = sorted(m.name for m in pkgutil.walk_packages(pipeline.__path__, 'pipeline.'))\n"
        "for n in names:\n"
        "    importlib.import_module(n)\n"
        "from pipeline.sim import (SIM_VERSION, ConvexParts, IKSolution, Scene, convex_decomposition,\n"
        "                          object_pose, placement, solve_ik)\n"
        "print(len(names), 'pybullet' in sys.modules, calls)\n"
    )
    n_modules, loaded, calls = out.stdout.split(maxsplit=2)
    assert int(n_modules) > 40  # the walk found the tree
    assert (loaded, calls.strip()) == ("False", "[]")
    assert BANNER not in out.stderr


def test_quiet_pybullet_hides_the_banner_a_plain_import_prints():
    loud = _run("import pybullet")
    assert BANNER in loud.stderr  # the banner exists, so its absence below means something
    quiet = _run(
        "from pipeline.sim import Scene, quiet_pybullet\n"
        "import sys\n"
        "with Scene() as scene:\n"
        "    assert 'pybullet' in sys.modules and scene.client is not None\n"
        "pb = quiet_pybullet()\n"
        "c = pb.connect(pb.DIRECT)\n"
        "pb.disconnect(physicsClientId=c)\n"
        "print(pb.__name__)\n"
    )
    assert quiet.stdout.split()[-1] == "pybullet"
    assert BANNER not in quiet.stderr


def test_sim_names_resolve_lazily_to_the_submodules_objects():
    out = _run(
        "import sys\n"
        "import pipeline.sim as sim\n"
        "import pipeline.sim.constants\n"
        "assert 'pybullet' not in sys.modules\n"
        "from pipeline.sim import Scene, placement, solve_ik, SIM_VERSION\n"
        "from pipeline.sim import body, camera, constants, gripper, robot, scene\n"
        "assert Scene is scene.Scene and placement is body.placement\n"
        "expected = '.'.join(f\"{m.__name__.rsplit('.', 1)[1]}{m.VERSION}\"\n"
        "                    for m in (constants, scene, robot, gripper, camera, body))\n"
        "assert SIM_VERSION == expected, (SIM_VERSION, expected)\n"
        "try:\n"
        "    sim.no_such_name\n"
        "except AttributeError:\n"
        "    print('AttributeError')\n"
        "print(SIM_VERSION, 'pybullet' in sys.modules)\n"
    )
    lines = out.stdout.split("\n")
    assert lines[0] == "AttributeError"
    version, loaded = lines[1].split()
    assert version.startswith("constants") and ".body" in version and loaded == "False"
