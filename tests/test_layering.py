"""The dependency direction cli → workers → pipeline (docs/architecture.md), checked on the import graph."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "pipeline": {"workers", "cli", "celery", "rerun", "redis", "kombu", "typer"},
    "workers": {"cli", "typer"},
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_no_import_against_the_layering(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"no modules found under {package}/"
    offenders = {
        str(f.relative_to(ROOT)): sorted(_imports(f) & FORBIDDEN[package]) for f in files
    }
    assert {k: v for k, v in offenders.items() if v} == {}


def test_checker_catches_a_bad_import(tmp_path):
    bad = tmp_path / "m.py"
    bad.write_text("import os\nfrom workers.tasks import segment\ndef f():\n    import cli.main\n")
    assert _imports(bad) & FORBIDDEN["pipeline"] == {"workers", "cli"}


def test_import_linter_contracts_hold():
    """The same rules as import-linter contracts (pyproject.toml), which also see indirect imports."""
    import subprocess
    import sys

    exe = Path(sys.executable).with_name("lint-imports")
    if not exe.exists():
        pytest.skip("import-linter is not installed (it comes with the [dev] extra)")
    out = subprocess.run([str(exe), "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
    assert "3 kept, 0 broken" in out.stdout
