"""``taskctl eval WHAT``: the evaluations (detector, align, ...).

Each evaluator lives in its own module under ``taskctl/evaluation/`` with
``add_parser(subparsers)``, which adds ``taskctl eval <what>`` and sets ``func``; this
module only lists them.
"""

from __future__ import annotations

import importlib
from typing import Any

#: Evaluator modules, in the order ``taskctl eval --help`` lists them.
EVALUATORS: tuple[str, ...] = (
    "taskctl.evaluation.detector",
    "taskctl.evaluation.align",
    "taskctl.evaluation.faults",
    "taskctl.evaluation.paper",
)


def register(sub: Any) -> None:
    p = sub.add_parser("eval", help="evaluate the detector, the alignment methods, the paper's experiments",
                       description="Evaluations of the product's parts and of the whole assembly.")
    es = p.add_subparsers(dest="evaluation", metavar="WHAT", parser_class=type(p))
    es.required = True
    for name in EVALUATORS:
        importlib.import_module(name).add_parser(es)
