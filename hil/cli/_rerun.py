"""`hil rerun LOG`: a logged run run again from its log alone (docs/test_plans.md, "Rerunning a
run from its log").

The log holds what the run was made of: the plan's bytes, the DBC and the I/O map, the effective
plant parameters (attachments, each under its SHA-256 in the `provenance` record), the seed
(in the plan), the controller and pacing (`run`) and the options the run was given
(`run_options`: bus, timeouts). The rerun checks every attachment against its hash, loads the
plan against the logged contract, checks that the plan gives the logged parameters in this
sbw-hil, and runs it as `hil run PLAN --controller LABEL` would, with the logged options
(bus options on the command line win).

In lockstep with an in-process controller a run depends on nothing but those inputs: the rerun
compares its log with LOG (the frame stream as tests/guard does, and every event: faults,
detections, assertions, verdict and metrics) and says "identical" or what differs. A realtime
run (wall-clock pacing) or one against an external ECU cannot be bit-identical; the rerun says
so and compares nothing.

Exit status: as `hil run`'s, and 1 when a rerun that should be identical is not; 2 for a log it
cannot rerun (not an sbw-hil run log, a missing or altered attachment, a plan or contract this
sbw-hil does not load).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from hil.errors import LogReadError, UsageError

from . import _args
from ._interrupt import stop_on_signals

# the run's bus, as `hil run` takes it; given here it replaces the logged one
RERUN_BUS = {
    "interface": "python-can interface (default: the logged run's; a realtime rerun runs on this bus)",
    "channel": "python-can channel (default: the logged run's)",
    "bitrate": "bit/s (default: the logged run's)",
}
_SHOWN = 3  # differences named in the one line that says a rerun differs


def add_subparser(subparsers: Any) -> None:
    r = subparsers.add_parser("rerun", help="run a logged run again from its log alone (plan, contract, parameters, "
                                            "options); in lockstep the same frames and verdict")
    r.add_argument("log", metavar="LOG", help="an MCAP log of `hil run` (or a sweep, or the pytest plugin)")
    _args.add_bus(r, RERUN_BUS)
    _args.add_plan_runs(r)  # with --no-log nothing is compared with LOG
    r.set_defaults(func=cmd_rerun, polls_stop=True)


# ------------------------------------------------------------------------------ reading the log

@dataclass(frozen=True)
class LoggedRun:
    """What a run log says its run was made of, its attachments checked against their hashes."""

    path: Path
    plan_path: str  # as the run named it: the plan's errors, default name and contract files
    controller: str  # the label
    controller_name: str
    pacing: str
    sources: dict[str, bytes]  # role (plan, dbc, map, params) -> the attachment's bytes
    file_names: dict[str, str]  # role -> the file it was read from (dbc, map)
    provenance: dict[str, str]
    options: dict[str, Any]  # the run_options record, decoded

    @property
    def reproducible(self) -> str:
        """"" if a rerun must be bit-identical, else why it cannot be."""
        if self.pacing != "lockstep":
            return f"it ran with {self.pacing} pacing (wall clock)"
        if self.controller_name == "external":
            return "its controller is an external ECU"
        return ""


def read_logged_run(path: Path) -> tuple[LoggedRun, Any]:
    """The logged run and its RunLog, or LogReadError: one line naming the log and what is wrong."""
    from hil.logs import open_log
    from hil.plans import LOG_ATTACHMENTS

    try:
        log = open_log(path)
    except OSError as e:
        raise LogReadError(f"{path}: {e.strerror or e}") from None
    damaged = f" (the log is damaged: {log.damaged})" if log.damaged else ""
    meta = log.metadata
    if "sbw_hil_log" not in meta:
        raise LogReadError(f"{path}: not an sbw-hil run log (no sbw_hil_log metadata){damaged}")
    run = meta.get("run")
    if run is None or not {"plan_path", "controller", "pacing"} <= set(run):
        raise LogReadError(f"{path}: not the log of a plan run (no run metadata with its plan and controller)"
                           f"{damaged}")
    prov = meta.get("provenance")
    if prov is None:
        raise LogReadError(f"{path}: no provenance metadata: written by an sbw-hil that did not log what a rerun "
                           f"needs{damaged}")
    sources: dict[str, bytes] = {}
    for role, name in LOG_ATTACHMENTS.items():
        data = log.attachments.get(name)
        if data is None:
            raise LogReadError(f"{path}: no {role} in the log (attachment {name}){damaged}")
        recorded, found = prov.get(f"{role}_sha256", ""), hashlib.sha256(data).hexdigest()
        if found != recorded:
            raise LogReadError(f"{path}: attachment {name} does not match its provenance hash (sha256 {found[:16]}..., "
                               f"recorded {recorded[:16] or 'none'}...): the log was altered or damaged")
        sources[role] = data
    options = {}
    for k, v in meta.get("run_options", {}).items():
        try:
            options[k] = json.loads(v)
        except ValueError:
            raise LogReadError(f"{path}: run_options metadata: {k} is not JSON ({v[:40]!r})") from None
    files = {role: Path(run.get(f"{role}_path") or LOG_ATTACHMENTS[role]).name for role in ("dbc", "map")}
    return LoggedRun(path, run["plan_path"], run["controller"], run.get("controller_name", run["controller"]),
                     run["pacing"], sources, files, dict(prov), options), log


def rebuild(run: LoggedRun, folder: Path) -> tuple[Any, Any]:
    """(the plan, the contract) from the logged bytes; the DBC and map are written into `folder`
    (cantools and the map loader read files). LogReadError if this sbw-hil does not load them or
    if the plan gives other plant parameters here than the logged run had."""
    from hil.contract import ContractError, load_contract
    from hil.plans import PlanError, canonical_params, effective_params, load_plan, vocabulary

    files = {}
    for role in ("dbc", "map"):
        (folder / role).mkdir()
        files[role] = folder / role / run.file_names[role]
        files[role].write_bytes(run.sources[role])
    try:
        contract = load_contract(files["dbc"], files["map"])
    except ContractError as e:
        where = str(e).replace(str(folder / "dbc") + "/", "").replace(str(folder / "map") + "/", "")
        raise LogReadError(f"{run.path}: its contract does not load in this sbw-hil: {where}") from None
    try:
        plan = load_plan(run.plan_path, vocabulary(contract), source=run.sources["plan"])
    except PlanError as e:
        raise LogReadError(f"{run.path}: its plan does not load in this sbw-hil: {e}") from None
    now = canonical_params(effective_params(plan))
    if now != run.sources["params"]:
        raise LogReadError(f"{run.path}: the plan gives other plant parameters in this sbw-hil than the logged run "
                           f"had ({_param_changes(run.sources['params'], now)}); rerun it with the sbw-hil that "
                           f"wrote it ({run.provenance.get('version')}, git {run.provenance.get('git_revision')})")
    return plan, contract


def _param_changes(logged: bytes, now: bytes) -> str:
    a, b = json.loads(logged), json.loads(now)
    diff = [f"{k}: {a.get(k, '-')!r} logged, {b.get(k, '-')!r} now" for k in sorted(set(a) | set(b))
            if a.get(k) != b.get(k)]
    return "; ".join(diff[:_SHOWN]) + (f"; {len(diff) - _SHOWN} more" if len(diff) > _SHOWN else "")


def rerun_options(run: LoggedRun, args: argparse.Namespace) -> Any:
    """The logged run's options for its rerun: its controller and logged options; each bus option
    and the log directory the command line gives instead."""
    from hil.plans import RunOptions

    logged = run.options
    bus = {k: getattr(args, k) if getattr(args, k) is not None else logged.get(k)
           for k in ("interface", "channel", "bitrate")}
    bus["bus_kwargs"] = _args.bus_kwargs(args) if args.bus_kwargs else dict(logged.get("bus_kwargs") or {})
    defaults = RunOptions()
    return RunOptions(**bus, controller=run.controller, log_dir=None if args.no_log else Path(args.log_dir),
                      also=tuple(logged.get("also") or ()), timeout_s=args.timeout,
                      alive_timeout_s=logged.get("alive_timeout_s", defaults.alive_timeout_s),
                      lockstep_timeout_s=logged.get("lockstep_timeout_s", defaults.lockstep_timeout_s),
                      log_decoded=logged.get("log_decoded", defaults.log_decoded))


# ------------------------------------------------------------------------------ comparing

@dataclass(frozen=True)
class LogStream:
    """What a rerun is compared by: the frame stream's count and SHA-256 (simulated time,
    direction, id, flags, dlc, data in logged order: the refactoring guard's digest) and every
    event (the log time aside: it may carry the wall-clock start)."""

    frames: int
    sha256: str
    events: list[dict[str, Any]]

    @property
    def verdict(self) -> str | None:
        return next((e["detail"] for e in reversed(self.events) if e.get("kind") == "verdict"), None)


def log_stream(log: Any) -> LogStream:
    """The log's LogStream, in one pass over its frames and events."""
    from hil.logs import TOPIC_EVENTS, TOPIC_FRAMES

    h, n, events = hashlib.sha256(), 0, []
    for topic, _, r in log.iter_records([TOPIC_FRAMES, TOPIC_EVENTS]):
        if topic == TOPIC_EVENTS:
            r.pop("timestamp", None)  # the UTC instant: the run's start differs, its clock `t` does not
            events.append(r)
            continue
        flags = (r.get("is_extended"), r.get("is_fd"), r.get("is_error"), r.get("is_rtr"))
        data = [] if r.get("is_rtr") else list(r["data"])[: r["dlc"]]  # a CDR frame holds 64 bytes
        h.update(repr((r["timestamp"], r["direction"], r["id"], flags, r["dlc"], data)).encode())
        n += 1
    return LogStream(n, h.hexdigest(), events)


def differences(old: LogStream, new: LogStream) -> list[str]:
    """What differs between two logs of the same run, frames first; [] when they are identical."""
    out = []
    if (old.frames, old.sha256) != (new.frames, new.sha256):
        out.append(f"frames: {old.frames} (sha256 {old.sha256[:12]}) logged, {new.frames} (sha256 "
                   f"{new.sha256[:12]}) now")
    if len(old.events) != len(new.events):
        out.append(f"events: {len(old.events)} logged, {len(new.events)} now")
    for i, (a, b) in enumerate(zip(old.events, new.events)):
        if a != b:
            keys = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
            out.append(f"event {i} ({a.get('kind')} {a.get('detail')!r}): " +
                       ", ".join(f"{k} {a.get(k)!r} -> {b.get(k)!r}" for k in keys[:_SHOWN]))
    return out


# ------------------------------------------------------------------------------ the command

def cmd_rerun(args: argparse.Namespace) -> int:
    from hil.logs import open_log
    from hil.plans import code_version, format_table, run_plan

    from ._run import _print_run, _Progress, _summary, exit_status

    if args.timeout is not None and not args.timeout > 0:
        raise UsageError(f"--timeout must be > 0 s, got {args.timeout}")
    path = Path(args.log)
    logged, old = read_logged_run(path)
    version, revision = code_version()
    made_by = (logged.provenance.get("version"), logged.provenance.get("git_revision"))
    if made_by != (version, revision):
        _note(f"{path} was written by sbw-hil {made_by[0]} (git {made_by[1]}); this is {version} (git {revision})")
    why_not = logged.reproducible
    if why_not:
        _note(f"{path}: the rerun cannot be bit-identical: {why_not}")
    progress = _Progress(not args.quiet and not args.json)
    opts = replace(rerun_options(logged, args), progress=progress)
    if opts.interface not in (None, "virtual") and opts.channel is None:
        raise UsageError(f"--interface {opts.interface} needs --channel (e.g. can0, vcan0)")
    with tempfile.TemporaryDirectory(prefix="hil-rerun-") as tmp:
        plan, contract = rebuild(logged, Path(tmp))
        with stop_on_signals() as stop:
            res = run_plan(plan, opts, contract=contract, stop=stop.is_set)
            interrupted = stop.is_set()
    progress.done()
    for out in res.runs:
        if args.json:
            print(json.dumps(out.as_json()), flush=True)
        else:
            _print_run(out, format_table)
    if not args.json:
        print(_summary(res.runs))
    if interrupted or any(o.verdict == "aborted" for o in res.runs):
        return 130
    status = exit_status([o.verdict for o in res.runs if not o.reference])
    mine = next(o for o in res.runs if o.controller == logged.controller)  # run_plan ran the label asked for
    if mine.log is None:
        _note(f"not compared with {path} (--no-log)")
        return status
    then = log_stream(old)
    if why_not:
        _note(f"{path}: verdict {then.verdict or 'none (it did not finish)'} then, {mine.verdict} now")
    elif then.verdict is None:
        _note(f"not compared with {path}: it did not finish (no verdict in it)")
    else:
        found = differences(then, log_stream(open_log(mine.log)))
        if found:
            _note(f"differs from {path}: " + "; ".join(found[:_SHOWN]) +
                  (f"; {len(found) - _SHOWN} more" if len(found) > _SHOWN else ""))
            return 1
        _note(f"identical to {path}: {then.frames} frames (sha256 {then.sha256[:16]}), every event, "
              f"verdict {mine.verdict}")
    return status


def _note(text: str) -> None:
    print(f"hil rerun: {text}", file=sys.stderr)
