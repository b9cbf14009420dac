"""A plan as test items (the pytest plugin): which of its controllers must run together."""

from __future__ import annotations

import dataclasses

from . import _assertions as A
from ._plan import Plan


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
