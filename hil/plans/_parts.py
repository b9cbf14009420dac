"""A plan as test items (the pytest plugin, `hil run --junit`): which of its controllers must run
together, and what one run reports as name/value properties."""

from __future__ import annotations

import dataclasses
import json

from . import _assertions as A
from ._plan import Plan
from ._provenance import flatten
from ._runner import RunOutcome


def plan_parts(plan: Plan) -> list[Plan]:
    """The plan cut where no comparison joins its controllers: each part is the plan with the
    controllers that must run in one process (a comparison reads both runs), in plan order."""
    labels = [c.label for c in plan.controllers]
    root = {label: label for label in labels}

    def find(label: str) -> str:
        while root[label] != label:
            label = root[label]
        return label

    for c in plan.assertions:
        if isinstance(c, A.CompareCheck) and c.other in root:
            for label in labels:
                if A.applies(c, label):
                    root[find(label)] = find(c.other)
    parts: dict[str, list[int]] = {}
    for i, label in enumerate(labels):
        parts.setdefault(find(label), []).append(i)
    return [dataclasses.replace(plan, controllers=tuple(plan.controllers[i] for i in idx)) for idx in parts.values()]


def run_properties(out: RunOutcome) -> list[tuple[str, str]]:
    """A run's JSON line as flat (name, value) pairs for JUnit <properties>: verdict, error, each
    assertion's status, the metrics, every provenance key there is, the log. Values as the JSON
    writes them (null for a value that is not finite), strings as they are."""
    obj = out.as_json()
    pairs: list[tuple[str, object]] = [("verdict", obj["verdict"])]
    if obj.get("error"):
        pairs.append(("error", obj["error"]))
    pairs += [(f"assertion.{a['name']}", a["status"]) for a in obj["assertions"]]
    pairs += [(f"metrics.{k}", v) for k, v in obj["metrics"].items()]
    pairs += [(f"provenance.{k}", v) for k, v in flatten(obj.get("provenance") or {}).items()]
    if obj.get("log"):
        pairs.append(("log", obj["log"]))
    return [(k, v if isinstance(v, str) else json.dumps(v)) for k, v in pairs]
