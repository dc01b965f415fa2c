"""The versions that change results and so enter every artifact key (docs/architecture.md, "Store").

Two kinds:

- **code**: the `VERSION` of every `pipeline` module a stage's result depends on. The set
  of modules is derived, not listed by hand: the `pipeline` modules that the stage's own
  `workers.stages.*` module imports (at module level or inside functions), and theirs,
  transitively. It is read from the source with `ast`, without importing anything, so
  the CLI can compute a whole job's keys in milliseconds;
- **environment**: the libraries whose upgrade may change a stage's numbers.
"""

from __future__ import annotations

import ast
import functools
from importlib import metadata
from pathlib import Path

# Libraries whose upgrade may change a stage's numbers: every one whose output ends up in
# an artifact (geodesics: potpourri3d; the mesh stage's booleans: manifold3d; the
# dataset's marching cubes: scikit-image).
_LIBRARIES = ("numpy", "scipy", "scikit-learn", "open3d", "pybullet", "trimesh", "robust-laplacian", "pycpd",
              "potpourri3d", "manifold3d", "scikit-image")

_ROOT = Path(__file__).resolve().parents[1]
#: Packages whose modules are followed: pure computation, and the stage declarations.
_FOLLOWED = ("pipeline", "workers.stages")


@functools.lru_cache(maxsize=1)
def environment_versions() -> dict[str, str]:
    out: dict[str, str] = {}
    for lib in _LIBRARIES:
        try:
            out[lib] = metadata.version(lib)
        except metadata.PackageNotFoundError:
            out[lib] = "absent"
    return out


def module_path(name: str) -> Path | None:
    """The source file of module `name` under the project root, or None if not ours."""
    parts = name.split(".")
    base = _ROOT.joinpath(*parts)
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _followed(name: str) -> bool:
    return any(name == p or name.startswith(p + ".") for p in _FOLLOWED) and name != "workers.stages"


@functools.lru_cache(maxsize=None)
def _parsed(name: str) -> tuple[tuple[str, ...], int | None]:
    """(modules `name` imports that we follow, its literal `VERSION` or None)."""
    path = module_path(name)
    if path is None:
        return (), None
    tree = ast.parse(path.read_text(), filename=str(path))
    imported: set[str] = set()
    version = None
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            if node.level:  # relative: resolve against this module's package
                package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
                base = ".".join([*package[: len(package) - (node.level - 1)], node.module])
            else:
                base = node.module
            imported.add(base)
            # `from pipeline import objects` imports a module, `from pipeline.x import f` a name
            imported.update(f"{base}.{a.name}" for a in node.names if module_path(f"{base}.{a.name}"))
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "VERSION" for t in node.targets):
            if isinstance(node.value, ast.Constant) and isinstance(node.value.value, int):
                version = node.value.value
    out: set[str] = set()
    for m in imported:
        parts = m.split(".")
        # importing a.b.c runs a/__init__ and a/b/__init__ too
        for i in range(1, len(parts) + 1):
            prefix = ".".join(parts[:i])
            if _followed(prefix) and module_path(prefix):
                out.add(prefix)
    out.discard(name)
    return tuple(sorted(out)), version


@functools.lru_cache(maxsize=None)
def module_closure(name: str) -> tuple[str, ...]:
    """Every followed module `name` depends on, itself included, sorted."""
    seen: set[str] = set()
    todo = [name]
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        todo.extend(_parsed(m)[0])
    return tuple(sorted(seen))


def code_versions(name: str) -> dict[str, int]:
    """{pipeline module: VERSION} over the closure of the stage module `name`."""
    out = {}
    for m in module_closure(name):
        version = _parsed(m)[1]
        if m.startswith("pipeline") and version is not None:
            out[m] = version
    return out


def unversioned(name: str) -> list[str]:
    """Modules in the closure of `name` that compute something but declare no VERSION
    (a change to them would not reach the cache key): the tests keep this empty."""
    out = []
    for m in module_closure(name):
        if not m.startswith("pipeline") or _parsed(m)[1] is not None:
            continue
        tree = ast.parse(module_path(m).read_text())
        if any(isinstance(n, (ast.FunctionDef, ast.ClassDef)) for n in tree.body):
            out.append(m)
    return out
