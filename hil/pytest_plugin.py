"""pytest plugin (entry point `pytest11: sbw_hil`): YAML test plans in folders named `test_plans`
are collected as test items, one item per controller of a plan.

    pytest test_plans/                # every plan, every controller
    pytest test_plans/ --junitxml=out.xml
    pytest test_plans/return_to_center.yaml -k ladrc

A plan runs once per session (its controllers are compared with one another), the first time one
of its items runs; each item then passes or fails on its own controller's assertions, and a
failure shows the verdict table. Options: --hil-log-dir DIR (default logs/), --hil-no-log.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest


def pytest_addoption(parser: Any) -> None:
    g = parser.getgroup("sbw-hil", "sbw-hil test plans")
    g.addoption("--hil-log-dir", default="logs", help="where plan runs write MCAP logs (default logs/)")
    g.addoption("--hil-no-log", action="store_true", help="plan runs write no MCAP log")


def pytest_collect_file(file_path: Path, parent: Any) -> Any:
    if file_path.suffix in (".yaml", ".yml") and "test_plans" in file_path.parts[:-1]:
        return PlanFile.from_parent(parent, path=file_path)
    return None


class PlanFailure(Exception):
    def __init__(self, text: str) -> None:
        super().__init__(text)
        self.text = text


class PlanFile(pytest.File):
    def collect(self) -> Any:
        from hil.plans import PlanError, load_plan

        try:
            plan = load_plan(self.path)
        except PlanError as e:
            raise self.CollectError(str(e)) from None
        self.plan = plan
        self._result: Any = None
        for spec in plan.controllers:
            yield PlanItem.from_parent(self, name=spec.label, spec=spec)

    def result(self) -> Any:
        if self._result is None:
            from hil.plans import RunOptions, run_plan

            cfg = self.config
            log_dir = None if cfg.getoption("--hil-no-log") else Path(cfg.getoption("--hil-log-dir"))
            self._result = run_plan(self.plan, RunOptions(log_dir=log_dir))
        return self._result


class PlanItem(pytest.Item):
    def __init__(self, *, spec: Any, **kw: Any) -> None:
        super().__init__(**kw)
        self.spec = spec

    def runtest(self) -> None:
        from hil.plans import format_table

        res = self.parent.result()
        out = next(o for o in res.runs if o.controller == self.spec.label)
        self.user_properties.append(("verdict", out.verdict))
        if out.log:
            self.user_properties.append(("log", out.log))
        if out.verdict != "pass":
            head = f"{out.plan} / {out.controller}: {out.verdict.upper()}"
            if out.error:
                head += f" ({out.error})"
            table = format_table(out.results) if out.results else ""
            raise PlanFailure(f"{head}\n{table}\nlog: {out.log}")

    def repr_failure(self, excinfo: Any, style: Any = None) -> Any:
        if isinstance(excinfo.value, PlanFailure):
            return excinfo.value.text
        return super().repr_failure(excinfo)

    def reportinfo(self) -> tuple[Any, int, str]:
        return self.path, 0, f"plan {self.parent.plan.name} [{self.spec.label}]"
