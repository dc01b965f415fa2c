"""Table I arithmetic from per-trial records (a hand-made set whose answer is known)."""

import pytest

from pipeline.errors import InvalidInputError
from pipeline.results import PAPER_TOTALS, tabulate


def _trial(obj, d, method, t, lift, rotate, shake, part):
    return {"object": obj, "deformation": d, "method": method, "trial": t,
            "lift": lift, "rotate": rotate, "shake": shake, "part": part}


def test_rates_per_configuration_and_totals_per_method():
    records = [
        # pliers d1 fm: 3 lifts, 2 rotations, 1 shake, parts 3/3
        _trial("pliers", 1, "fm", 1, True, True, True, True),
        _trial("pliers", 1, "fm", 2, True, True, False, True),
        _trial("pliers", 1, "fm", 3, True, False, False, True),
        # pliers d2 fm: one trial found no grasp (all false), parts 1/3
        _trial("pliers", 2, "fm", 1, False, False, False, False),
        _trial("pliers", 2, "fm", 2, True, True, True, False),
        _trial("pliers", 2, "fm", 3, True, True, True, True),
        # icp on d1: nothing holds, the fingers land on the part once
        _trial("pliers", 1, "icp", 1, False, False, False, True),
        _trial("pliers", 1, "icp", 2, False, False, False, False),
        _trial("pliers", 1, "icp", 3, False, False, False, False),
    ]
    table = tabulate(records)
    rows = {(r["deformation"], r["method"]): r for r in table["rows"]}
    assert rows[(1, "fm")] == {"object": "pliers", "deformation": 1, "method": "fm", "trials": 3,
                               "lift": 100.0, "rotate": pytest.approx(200 / 3), "shake": pytest.approx(100 / 3),
                               "part": 100.0}
    assert rows[(2, "fm")]["lift"] == pytest.approx(200 / 3) and rows[(2, "fm")]["part"] == pytest.approx(100 / 3)
    assert table["totals"]["fm"] == {"trials": 6, "lift": pytest.approx(500 / 6), "rotate": pytest.approx(400 / 6),
                                     "shake": pytest.approx(300 / 6), "part": pytest.approx(400 / 6)}
    assert table["totals"]["icp"]["lift"] == 0.0 and table["totals"]["icp"]["part"] == pytest.approx(100 / 3)
    assert list(table["totals"]) == ["fm", "icp"]


def test_objects_without_part_labels_have_no_part_rate():
    table = tabulate([_trial("mine", 1, "fm", 1, True, True, False, None)])
    assert table["rows"][0]["part"] is None and table["totals"]["fm"]["shake"] == 0.0


def test_impossible_records_are_refused():
    with pytest.raises(InvalidInputError, match="stop at the first drop"):
        tabulate([_trial("pliers", 1, "fm", 1, False, True, False, True)])
    with pytest.raises(InvalidInputError, match="needs"):
        tabulate([{"object": "pliers", "lift": True}])


def test_the_paper_totals_are_the_published_ones():
    assert PAPER_TOTALS["fm"] == {"lift": 100.0, "rotate": 93.75, "shake": 81.25, "part": 93.75}
    assert PAPER_TOTALS["icp"]["shake"] == 12.5


def test_the_paper_row_stands_beside_the_papers_objects_only():
    """`run`/`table1` print the paper's totals under the table; beside a variant or an
    imported object they compare nothing: the row names those objects, its cells empty."""
    from cli.table1_view import table_lines

    own = tabulate([_trial("pliers", 1, "fm", 1, True, True, True, True)])
    assert any(line.startswith("Paper (Table I totals)") for line in table_lines(own, PAPER_TOTALS))
    for other in ("pliers-b", "mine"):
        table = tabulate([_trial("pliers", 1, "fm", 1, True, True, True, True),
                          _trial(other, 1, "fm", 1, True, True, True, True)])
        lines = table_lines(table, PAPER_TOTALS)
        assert not any("Paper (Table I" in line for line in lines), other
        (row,) = [line for line in lines if line.startswith("Paper")]
        assert row.split()[:5] == ["Paper:", "no", "figures", "for", other]
        assert set(row.split()[5:]) == {"-"}, row
