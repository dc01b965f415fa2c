"""Trial results in the paper's Table I layout: per object and configuration (target
deformation) Lift / Rot. / Shake / Part in % for each method, a totals row per method,
the paper's totals beside them; then one line per trial."""

from __future__ import annotations

from typing import Iterable

from pipeline import objects

TESTS = ("lift", "rotate", "shake", "part")
HEADS = {"lift": "Lift", "rotate": "Rot.", "shake": "Shake", "part": "Part"}


def _pct(v) -> str:
    return "-" if v is None else f"{v:.0f}" if float(v).is_integer() else f"{v:.2f}"


def _methods(table: dict) -> list[str]:
    return list(table["totals"])


def table_lines(table: dict, paper: dict | None = None, *, markdown: bool = False) -> list[str]:
    """The table as text lines (fixed width) or Markdown rows."""
    methods = _methods(table)
    has_part = any(r["part"] is not None for r in table["rows"])
    tests = TESTS if has_part else TESTS[:3]
    cells_head = [f"{m.upper()} {HEADS[t]}" for m in methods for t in tests]
    rows: list[list[str]] = []
    by = {(r["object"], r["deformation"], r["method"]): r for r in table["rows"]}
    objects_ = list(dict.fromkeys(r["object"] for r in table["rows"]))
    for name in objects_:
        for d in sorted({r["deformation"] for r in table["rows"] if r["object"] == name}):
            cells = []
            for m in methods:
                r = by.get((name, d, m))
                cells += [_pct(r[t]) if r else "-" for t in tests]
            rows.append([f"{name} C{d}", *cells])
    rows.append(["Total", *[_pct(table["totals"][m][t]) for m in methods for t in tests]])
    # the paper's figures are of its own four objects: beside a variant or an imported
    # object they compare nothing, and the row says so rather than vanish unexplained
    others = [name for name in objects_ if name not in objects.OBJECT_NAMES]
    if paper and not others:
        rows.append(["Paper (Table I totals)", *[_pct(paper.get(m, {}).get(t)) if m in paper else "-"
                                          for m in methods for t in tests]])
    elif paper:
        rows.append([f"Paper: no figures for {', '.join(others)}", *["-"] * len(cells_head)])
    head = ["configuration", *cells_head]
    if markdown:
        out = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["---:"] * len(cells_head)) + "|"]
        out += ["| " + " | ".join(r) + " |" for r in rows]
        return out
    widths = [max(len(str(x[i])) for x in [head, *rows]) for i in range(len(head))]
    fmt = lambda r: "  ".join(str(v).ljust(w) if i == 0 else str(v).rjust(w) for i, (v, w) in enumerate(zip(r, widths)))
    return [fmt(head), "-" * len(fmt(head)), *map(fmt, rows)]


def trial_lines(trials: Iterable[dict]) -> list[str]:
    """One line per trial: which grasp was used and why earlier ones were not, each
    test's outcome, slip, the failure reason."""
    out = []
    for r in trials:
        tr = r["transfer"]
        rejected = ", ".join(f"{n} {reason}" for reason, n in tr["rejections"].items())
        grasp = (f"grasp {tr['chosen']}" + (f" ({rejected})" if rejected else "")) if tr["chosen"] is not None \
            else f"no grasp: {tr['reason']}"
        tests = " ".join(f"{t} {'ok' if r[t] else 'FAIL' if r[t] is not None else '-'}" for t in TESTS)
        slips = [f"{t} {s['mm']:.1f} mm/{s['deg']:.1f}°" for t, s in (r.get("slip") or {}).items()
                 if s and s.get("mm") is not None]
        out.append(f"{r['object']} C{r['deformation']} t{r['trial']} {r['method']:<4} {tests}; {grasp}"
                   + (f"; slip {', '.join(slips)}" if slips else "")
                   # a trial with no grasp has the transfer's reason as its failure: said once
                   + (f"; {r['failure']}" if r["failure"] and r["failure"] != tr.get("reason") else ""))
    return out
