"""pytest plugin (entry point `pytest11: sbw_hil`): YAML test plans in folders named `test_plans`
are collected as test items, one item per controller of a plan.

    pytest test_plans/                # every plan, every controller
    pytest test_plans/ --junitxml=out.xml
    pytest test_plans/ -n 2           # pytest-xdist: --dist loadgroup unless --dist says otherwise
    pytest test_plans/return_to_center.yaml -k ladrc

Each run happens once per session. Controllers that a comparison joins are one part of the plan
(hil.plans.plan_parts): the part runs whole the first time one of its items runs, and its items
carry one xdist_group, so pytest-xdist keeps them on one worker; a controller no comparison
names is a part of its own and may run on any worker. A plan on a bus other than the in-process
virtual one (SocketCAN, udp_multicast, a vendor interface) is grouped by that bus instead, so no
two runs share it at once. Each item passes or fails on its own controller's verdict, lasts its
own controller's run (the JUnit time) and carries hil.plans.run_properties as its user
properties (JUnit <properties>). Options: --hil-log-dir DIR (default logs/), --hil-no-log.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

_DIST = "sbw_hil_dist"  # the controller's --dist, passed to xdist's workers (they run with dist "no")


def pytest_addoption(parser: Any) -> None:
    g = parser.getgroup("sbw-hil", "sbw-hil test plans")
    g.addoption("--hil-log-dir", default="logs", help="where plan runs write MCAP logs (default logs/)")
    g.addoption("--hil-no-log", action="store_true", help="plan runs write no MCAP log")


@pytest.hookimpl(hookwrapper=True)
def pytest_cmdline_main(config: Any) -> Any:
    # Before xdist's own hook: -n without --dist would become "load", which ignores xdist_group and
    # splits a plan's compared controllers over workers. loadgroup is "load" for unmarked items.
    opt = config.option
    if getattr(opt, "numprocesses", None) and getattr(opt, "dist", "no") == "no" and not getattr(opt, "distload", False):
        opt.dist = "loadgroup"
    yield


@pytest.hookimpl(optionalhook=True)
def pytest_configure_node(node: Any) -> None:
    node.workerinput[_DIST] = node.config.option.dist


def pytest_configure(config: Any) -> None:
    # an xdist worker parses the command line again, where a loadgroup chosen above is not written,
    # and so would not send the controller its items' groups; tell it, as xdist's setup_config does
    if getattr(config, "workerinput", {}).get(_DIST) == "loadgroup":
        config.option.loadgroup = True


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: Any, call: Any) -> Any:
    result = yield
    if call.when == "call" and isinstance(item, PlanItem) and item.outcome is not None:
        # the part ran whole in its first item: each item lasts its own controller's run
        result.get_result().duration = item.outcome.wall_time_s


def pytest_collect_file(file_path: Path, parent: Any) -> Any:
    if file_path.suffix in (".yaml", ".yml") and "test_plans" in file_path.parts[:-1]:
        return PlanFile.from_parent(parent, path=file_path)
    return None


class PlanFailure(Exception):
    def __init__(self, text: str) -> None:
        super().__init__(text)
        self.text = text


def _unsplittable(dist: str | None, workers: int, bus: str | None, labels: list[str]) -> str | None:
    """Why this --dist on an xdist worker would run a part of a plan twice or beside another run
    on its bus; None when it does not (no xdist, loadgroup, one worker, nothing to keep together)."""
    if dist in (None, "loadgroup") or workers < 2:
        return None
    if bus is not None:
        return (f"it runs on the shared bus {bus}, and --dist {dist} may run it beside another run on that bus: "
                f"use --dist loadgroup (what -n gives without --dist)")
    if len(labels) > 1 and dist not in ("loadfile", "loadscope", "each"):
        return (f"its comparisons join {', '.join(labels)}, and --dist {dist} would split them over workers, "
                f"each running them all: use --dist loadgroup (what -n gives without --dist), loadfile or loadscope")
    return None


class PlanFile(pytest.File):
    def collect(self) -> Any:
        from hil.plans import PlanError, load_plan, plan_parts

        try:
            plan = load_plan(self.path)
        except PlanError as e:
            raise self.CollectError(str(e)) from None
        self.plan = plan
        self.parts = plan_parts(plan)
        self._done: dict[int, Any] = {}  # part -> its PlanResult, or the error it raised
        worker = getattr(self.config, "workerinput", {})  # set on xdist's workers only
        bus = None if plan.bus.interface == "virtual" else f"{plan.bus.interface}:{plan.bus.channel}"
        xdist = self.config.pluginmanager.hasplugin("xdist")
        part_of: dict[str, int] = {}
        for i, part in enumerate(self.parts):
            labels = [c.label for c in part.controllers]
            why = _unsplittable(worker.get(_DIST), int(worker.get("workercount", 1)), bus, labels)
            if why:
                raise self.CollectError(f"{self.path}: {why}")
            part_of.update(dict.fromkeys(labels, i))
        for spec in plan.controllers:
            item = PlanItem.from_parent(self, name=spec.label, spec=spec, part=part_of[spec.label])
            labels = [c.label for c in self.parts[item.part].controllers]
            group = f"bus {bus}" if bus else f"{self.nodeid}::{'+'.join(labels)}" if len(labels) > 1 else None
            if xdist and group:
                item.add_marker(pytest.mark.xdist_group(group))
            yield item

    def outcome(self, item: PlanItem) -> Any:
        """The item's run: its part runs (once) the first time one of the part's items asks."""
        from hil.plans import RunOptions, run_plan

        if item.part not in self._done:
            cfg = self.config
            log_dir = None if cfg.getoption("--hil-no-log") else Path(cfg.getoption("--hil-log-dir"))
            try:
                self._done[item.part] = run_plan(self.parts[item.part], RunOptions(log_dir=log_dir))
            except Exception as e:  # noqa: BLE001 - every item of the part reports it; none runs it again
                self._done[item.part] = e
        done = self._done[item.part]
        if isinstance(done, Exception):
            raise done
        out = next((o for o in done.runs if o.controller == item.spec.label), None)
        if out is None:  # the runner stops a plan at an aborted run
            raise PlanFailure(f"{self.plan.name} / {item.spec.label}: not run (an earlier run of the plan was aborted)")
        return out


class PlanItem(pytest.Item):
    def __init__(self, *, spec: Any, part: int, **kw: Any) -> None:
        super().__init__(**kw)
        self.spec = spec
        self.part = part
        self.outcome: Any = None

    def runtest(self) -> None:
        from hil.plans import format_table, run_properties

        out = self.outcome = self.parent.outcome(self)
        self.user_properties.extend(run_properties(out))
        if out.verdict != "pass":
            head = f"{out.plan} / {out.controller}: {out.verdict.upper()}"
            if out.error:
                head += f" ({out.error})"
            table = format_table(out.results) if out.results else ""
            raise PlanFailure(f"{head}\n{table}\nlog: {out.log}")

    def repr_failure(self, excinfo: Any, style: Any = None) -> Any:
        from hil.errors import HilError

        if isinstance(excinfo.value, PlanFailure):
            return excinfo.value.text
        if isinstance(excinfo.value, HilError):  # bad input or a run that could not start: its one line
            return str(excinfo.value)
        return super().repr_failure(excinfo)

    def reportinfo(self) -> tuple[Any, int, str]:
        return self.path, 0, f"plan {self.parent.plan.name} [{self.spec.label}]"
