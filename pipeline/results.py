"""Trial outcomes into the paper's Table I: success rates per configuration and totals.

A trial record is a dict with at least `object`, `deformation`, `method`, `trial` and
the outcome's booleans `lift`, `rotate`, `shake` (each true only if the object was still
held after that test; the tests run in order and stop at the first drop) and `part`
(both finger contacts in the region's footprint; None when the object has no part
labels). A configuration is one (object, deformation, method); its rate for a test is
the percentage of its trials that passed it. A method's total is the percentage over
all its trials, which equals the mean over configurations when every configuration has
the same number of trials (as in the paper: 4 objects x 4 deformations x 3 trials).
"""

from __future__ import annotations

from typing import Iterable, Mapping

from pipeline.errors import InvalidInputError

VERSION = 1

TESTS = ("lift", "rotate", "shake", "part")

#: The paper's Table I totals (de Farias et al. 2022), in %.
PAPER_TOTALS = {
    "fm": {"lift": 100.0, "rotate": 93.75, "shake": 81.25, "part": 93.75},
    "cpd": {"lift": 68.75, "rotate": 43.75, "shake": 43.75, "part": 56.25},
    "icp": {"lift": 31.25, "rotate": 18.75, "shake": 12.5, "part": 31.25},
}


def _rates(records: list[Mapping]) -> dict:
    out: dict = {"trials": len(records)}
    for test in TESTS:
        values = [r[test] for r in records if r.get(test) is not None]
        out[test] = None if not values else 100.0 * sum(bool(v) for v in values) / len(values)
    return out


def _check(r: Mapping) -> None:
    for k in ("object", "deformation", "method", "trial", "lift", "rotate", "shake"):
        if k not in r:
            raise InvalidInputError(f"a trial record needs {k!r}; got {sorted(r)}")
    if (r["rotate"] and not r["lift"]) or (r["shake"] and not r["rotate"]):
        raise InvalidInputError(f"trial {r['object']} d{r['deformation']} {r['method']} t{r['trial']}: "
                                "a later test passed after an earlier one failed (they stop at the first drop)")


def tabulate(records: Iterable[Mapping]) -> dict:
    """{"rows": [one per (object, deformation, method), in first-seen order, with
    "trials" and the rate of each test], "totals": {method: rates over all its trials}}."""
    records = list(records)
    for r in records:
        _check(r)
    groups: dict[tuple, list] = {}
    for r in records:
        groups.setdefault((r["object"], int(r["deformation"]), r["method"]), []).append(r)
    rows = [{"object": o, "deformation": d, "method": m, **_rates(rs)} for (o, d, m), rs in groups.items()]
    methods = list(dict.fromkeys(r["method"] for r in records))
    totals = {m: _rates([r for r in records if r["method"] == m]) for m in methods}
    return {"rows": rows, "totals": totals}
