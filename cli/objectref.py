"""What a command's OBJECT argument names: a dataset object or one imported with
`fmgrasp objects import` (workers.userobjects), resolved once, checked, with what a
job spec needs."""

from __future__ import annotations

from dataclasses import dataclass

from cli.common import fail, settings_for
from pipeline import objects


@dataclass(frozen=True)
class ObjectRef:
    """name; part_names without "body"; region: the default region (the paper's part, or
    None for an imported object: --region is then required); n_deformations (0 = the
    model); spec: the fields a job spec carries for it ({} for the dataset)."""

    name: str
    part_names: tuple[str, ...]
    region: str | None
    n_deformations: int
    imported: bool
    truth: bool
    spec: dict


def _imported(name: str):
    from pipeline.errors import PipelineError
    from workers import userobjects

    home = settings_for(None).home
    try:
        return userobjects.load_entry(home, name), [e.name for e in userobjects.list_entries(home)]
    except PipelineError as e:
        raise fail(str(e)) from None


def resolve(name: str) -> ObjectRef:
    """The object named `name`, or exit 2 listing every valid name."""
    if name in objects.OBJECT_NAMES or name in objects.VARIANT_NAMES:
        # part names stay empty here: they need the template built (seconds), part_names() builds it
        return ObjectRef(name, (), objects.region_part(name), objects.N_DEFORMATIONS, False, True, {})
    entry, names = _imported(name)
    if entry is None:
        valid = ", ".join([*objects.OBJECT_NAMES, *objects.VARIANT_NAMES, *names])
        raise fail(f"unknown object {name!r}; valid: {valid} (or import one: fmgrasp objects import --help)")
    return ObjectRef(entry.name, entry.part_names[1:], None, entry.n_deformations, True, entry.truth,
                     {"digests": list(entry.digests), "density": entry.density})


def part_names(ref: ObjectRef) -> tuple[str, ...]:
    """The named parts (builds the dataset template only when asked)."""
    return objects.object_info(ref.name).part_names if not ref.imported else ref.part_names


def put_user_objects(spec: dict) -> None:
    """Before a job runs: every imported object it names is in the store the workers
    read (it may have been cleared since the import)."""
    from pipeline.errors import PipelineError
    from workers import userobjects
    from workers.executor import get_store

    names = [spec["object"]] if spec.get("digests") else []
    names += list(spec.get("user_objects", {}))
    if not names:
        return
    home = settings_for(None).home
    try:
        for name in names:
            entry = userobjects.load_entry(home, name)
            if entry is None:
                raise fail(f"imported object {name!r} is no longer in the catalogue; import it again")
            userobjects.ensure_in_store(home, get_store(), entry)
    except PipelineError as e:
        raise fail(str(e)) from None


def target_choice(name: str, target: str | None) -> str | None:
    """--target: another object of `name`'s kind (a variant, sharing its template, so the
    ground truth holds) as the target of a job, or None for `name`'s own deformations."""
    if target is None or target == name:
        return None
    if resolve(name).imported:
        raise fail(f"{name} is an imported object: its targets are its own deformations (no --target)")
    base = objects.base_object(name)
    kind = [n for n in (*objects.OBJECT_NAMES, *objects.VARIANT_NAMES) if objects.base_object(n) == base and n != name]
    if target not in (*objects.OBJECT_NAMES, *objects.VARIANT_NAMES) or objects.base_object(target) != base:
        raise fail(f"--target {target!r}: not an object of {name}'s kind; valid: {', '.join(kind)}")
    return target


def target_deformations(text: str | None, name: str, target: str | None) -> list[int]:
    """--deformations of a job: 1-4 of the object itself, 0-4 of another object of its kind."""
    from cli.common import csv_option

    first = 0 if target else 1
    choices = range(first, resolve(target or name).n_deformations)
    return list(csv_option(text, choices, "deformation", int))
