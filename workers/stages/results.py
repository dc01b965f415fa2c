"""results: every trial of a job in one table, in the layout of the paper's Table I
(pipeline.results): lift / rotate / shake / part rates per object, deformation and
method, totals per method beside the paper's."""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.errors import InvalidInputError
from pipeline.params import Params, param
from pipeline.results import PAPER_TOTALS, tabulate
from workers.contract import Input, Stage


@dataclass(frozen=True)
class ResultsParams(Params):
    """labels[i] = [object, deformation, method, trial] of the i-th trial input."""

    labels: tuple = param((), help="[object, deformation, method, trial] of each trial, in input order")

    def check(self) -> None:
        for label in self.labels:
            if (not isinstance(label, (list, tuple)) or len(label) != 4 or not isinstance(label[0], str)
                    or not isinstance(label[2], str) or not all(isinstance(label[i], int) for i in (1, 3))):
                raise InvalidInputError(f"a trial label is [object, deformation, method, trial], got {label!r}")


def compute(inputs, p: ResultsParams):
    trials = inputs["trials"]
    if len(trials) != len(p.labels):
        raise InvalidInputError(f"results: {len(trials)} trials but {len(p.labels)} labels")
    records = []
    for (name, deformation, method, trial), art in zip(p.labels, trials):
        o = art.meta["outcome"]
        records.append({"object": name, "deformation": deformation, "method": method, "trial": trial,
                        "robot": o["robot"], "lift": o["lift"], "rotate": o["rotate"], "shake": o["shake"],
                        "part": o["part"], "failure": o["failure"], "slip": o["slip"],
                        "grip_width": o["grip_width"], "contact_template_vertices": o["contact_template_vertices"],
                        "contacts_object": o["contacts_object"], "sim_seconds": o["sim_seconds"],
                        "wall_seconds": o["wall_seconds"], "transfer": art.meta["transfer"], "trial_key": art.key})
    protocol = trials[0].meta["outcome"]["protocol"] if trials else {}
    return {}, {"table": tabulate(records), "trials": records, "paper": PAPER_TOTALS, "protocol": protocol}


def summarize(artifact, inputs, p) -> dict:
    return dict(artifact.meta)


STAGE = Stage(name="results", version=1, params=ResultsParams, inputs={"trials": Input("trial", many=True)},
              produces="results", compute=compute, summarize=summarize, limits=(120, 180))
