"""The logging observer's side of a run log: its file name (new_log_path) fits any file system,
and `hil run` with a plan name as long as the name rule allows."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from hil.cli import main
from hil.driver import RunClock
from hil.errors import LogError
from hil.logs import LogObserver, new_log_path, open_log

NAME_MAX = 255  # bytes in a file name on ext4, xfs, btrfs, tmpfs
PATH_MAX = 4096  # bytes in a path, its NUL included (Linux)
LONG_PLAN = "p" + "lan_name.long-" * 17 + "x" * 11  # 250 characters: a log stem new_log_path must shorten
LONGEST_NAME = "n" * 64  # the longest plan name the loader takes (docs/test_plans.md, "Input bounds")


def deep_folder(root: Path, total: int) -> Path:
    """A folder under root whose absolute path is `total` bytes long (components of 200 bytes)."""
    d = root.resolve()
    while len(os.fsencode(d)) < total - 201:
        d = d / ("d" * 200)
    return d / ("e" * (total - len(os.fsencode(d)) - 1))


def stem_of(path: Path) -> str:
    """The name without its -YYYYmmdd-HHMMSS stamp (and counter) and suffix."""
    return re.sub(r"-\d{8}-\d{6}(-\d+)?\.mcap$", "", path.name)


def test_log_names_fit_any_file_system(tmp_path: Path) -> None:
    assert len(LONG_PLAN) == 250
    stem = f"{LONG_PLAN}-ladrc_slow"
    for folder in (tmp_path / "logs", deep_folder(tmp_path, 3950)):
        path = new_log_path(folder, stem)
        assert len(os.fsencode(path.name)) <= NAME_MAX
        assert len(os.fsencode(path)) < PATH_MAX
        path.write_bytes(b"")  # the file system takes it: no ENAMETOOLONG
        assert len(os.fsencode(f"{path.stem}-report")) <= NAME_MAX  # `hil report`'s default folder for it
        short = stem_of(path)
        assert short.startswith(LONG_PLAN[:20])  # readable: the plan's name first
        again = new_log_path(folder, stem)  # deterministic: the same stem, the same short name
        assert stem_of(again) == short and again != path
        other = new_log_path(folder, stem.replace("ladrc_slow", "pi"))  # a hash of the whole stem
        assert stem_of(other) != short


def test_short_log_names_are_kept(tmp_path: Path) -> None:
    path = new_log_path(tmp_path / "logs", "return_to_center-ladrc")
    assert stem_of(path) == "return_to_center-ladrc" and path.parent.is_dir()


def write_plan(folder: Path, name: str, duration: str = "0.3 s") -> Path:
    """A short lockstep plan that passes."""
    plan = folder / "plan.yaml"
    plan.write_text(f"""\
name: {name}
duration: {duration}
seed: 1
scenario:
  speed: 30 km/h
  steering:
    - {{ramp_to: 5 deg, over: 0.2 s}}
controllers: [{{name: ladrc, label: ladrc_slow}}]
assertions:
  - {{max: u_dc_max, below: 13.6 V}}
""")
    return plan


def test_hil_run_logs_a_long_plan_name_in_a_deep_folder(tmp_path: Path, capsys) -> None:
    logs = deep_folder(tmp_path, 3900)
    assert main(["run", str(write_plan(tmp_path, LONGEST_NAME)), "--log-dir", str(logs), "--json"]) == 0
    (path,) = logs.iterdir()
    assert len(os.fsencode(path.name)) <= NAME_MAX
    log = open_log(path)
    assert log.complete and log.metadata["run"]["plan"] == LONGEST_NAME  # the full name, in the metadata
    assert str(path) in capsys.readouterr().out


def observer(path: Path, contract, also: tuple[str, ...] = ()) -> LogObserver:
    return LogObserver(path, metadata={"plan": "observer"}, attachments={}, contract=contract,
                       clock=RunClock(True, 0.0), also=also)


def test_observer_close_with_also_marks_the_log_not_clean(tmp_path: Path, contract) -> None:
    obs = observer(tmp_path / "run.mcap", contract, also=("candump",))
    obs.logger.event(0.5, "fault_injected", "x")
    obs.close(error=RuntimeError("boom"))
    log = open_log(tmp_path / "run.mcap")
    assert log.metadata["run_end"]["clean"] == "false" and "boom" in log.metadata["run_end"]["error"]
    assert log.events()[-1]["kind"] == "log_aborted"
    assert (tmp_path / "run.log").is_file()


def test_observer_that_cannot_open_a_file_is_one_log_error(tmp_path: Path, contract) -> None:
    with pytest.raises(LogError, match=f"^log {tmp_path}/gone/run.mcap: No such file or directory$"):
        observer(tmp_path / "gone" / "run.mcap", contract)
    (tmp_path / "run.log").mkdir()  # the candump file cannot be opened: the MCAP log is closed
    with pytest.raises(LogError, match=f"^log {tmp_path}/run.log: Is a directory$"):
        observer(tmp_path / "run.mcap", contract, also=("candump",))
    assert open_log(tmp_path / "run.mcap").complete


def test_a_real_run_log_is_valid_in_every_channel_and_one_bus(tmp_path: Path) -> None:
    """A hil run's own log (with a fault, so E2E statuses other than OK occur): every channel's
    messages against their schema by jsonschema and mcap-ros2-support, one bus named can0 for
    the embedded virtual bus (whose python-can channel is 20 characters), the python-can
    channel in the metadata, log times in UTC and the run's clock as `t`."""
    from hil.logs import validate
    from tests.logs.test_mcaplog import assert_every_channel_valid

    plan = tmp_path / "valid_channels.yaml"
    plan.write_text("name: valid_channels\nduration: 0.6 s\nscenario:\n  speed: 30 km/h\n  steering:\n"
                    "    - {ramp_to: 4 deg, over: 0.3 s}\n    - {return_to: 0 deg, over: 0.3 s}\n"
                    "controllers: ladrc\nfaults:\n"
                    "  - {at: 0.2 s, duration: 10 ms, kind: corrupt, message: command, what: crc}\n"
                    "assertions:\n  - {bus: e2e_errors, message: command, at_least: 5}\n")
    assert main(["run", str(plan), "--log-dir", str(tmp_path / "logs"), "--quiet"]) == 0
    (path,) = (tmp_path / "logs").glob("*.mcap")
    validate(path)
    assert_every_channel_valid(path, sample=1000)
    log = open_log(path)
    assert log.buses == ["can0"] and log.metadata["bus0"]["python_can_channel"].startswith("sbw-hil-")
    fr = log.frames()
    assert set(fr["channel"]) == {"can0"} and set(fr["direction"]) == {"tx", "rx"}
    epoch = int(log.metadata["sbw_hil_log"]["epoch_ns"])
    assert epoch > 1.7e18  # a UTC instant of this century, not 1970
    assert (fr["log_time_ns"] - epoch == (fr["timestamp"] * 1e9).round().astype("int64")).all()
    e2e = log.decoded("EcuCommand")["e2e"]
    assert e2e[0] == "INITIAL" and set(e2e[1:]) == {"OK"}  # the receiver's status of frames on the bus
    assert any(m["level"] == 3 for m in log.records("/log"))  # the fault as a foxglove.Log warning


def test_every_label_change_is_logged_also_next_to_a_truth_record(tmp_path: Path, contract) -> None:
    """/plant/labels gets a record at every change of the plant's labels, period by period: also
    a change that a truth period's record saw and that went back the period after (the
    observer once compared with the labels of its last own record and missed the way back).
    /plant/truth holds the plant's records, computed a chunk at a time, one every 10 ms."""
    from plant_rt import model as M
    from plant_rt.plant import Plant

    class Node:  # what the observer reads of a plant node
        period, ecu_status, k = 1e-3, {}, 0
        plant = Plant(jit=False)

        @property
        def t(self) -> float:
            return self.k * self.period

    node, obs = Node(), observer(tmp_path / "run.mcap", contract)
    obs.on_start(node)
    # truth records at periods 0, 10 and 20; at 10 and 20 a change that goes back a period later
    stages = [0] * 10 + [2, 0, 0, 0, 1, 1, 1, 1, 1, 1, 0, 1, 1]
    for k, stage in enumerate(stages):
        node.k = k
        node.plant.aux[M.A_STAGE] = stage
        node.plant.lg[M.L_T] = node.t
        obs.after_period(node)
    obs.close()
    log = open_log(tmp_path / "run.mcap")
    labels = log.read(["/plant/labels"])["/plant/labels"]
    changes = [(round(t * 1e3), s) for t, s in zip(labels["t"], labels["stage"])]
    assert changes == [(0, 0), (10, 2), (11, 0), (14, 1), (20, 0), (21, 1)]
    truth = log.truth()
    assert [round(t * 1e3) for t in truth["t"]] == [0, 10, 20] and list(truth["stage"]) == [0, 2, 0]


def test_a_runs_labels_agree_with_its_truth(tmp_path: Path) -> None:
    """In a real run's log (6 s of Fig. 8's cycles), /plant/labels read as a step function gives
    at every /plant/truth record that record's stage, quadrant and regen: the labels tested
    every period and the truth computed from the plant's records a chunk at a time agree."""
    import dataclasses

    import numpy as np

    from hil.plans import RunOptions, load_plan, run_plan

    plan = load_plan(Path(__file__).resolve().parents[2] / "test_plans/paper/fig8_cyclic_60s.yaml")
    plan = dataclasses.replace(plan, duration=6.0, controllers=plan.controllers[:1], assertions=())
    run = run_plan(plan, RunOptions(log_dir=tmp_path)).runs[0]
    log = open_log(run.log)
    truth, labels = log.truth(), log.read(["/plant/labels"])["/plant/labels"]
    assert len(labels["t"]) > 10 and len(truth["t"]) == 600  # the labels moved
    # the label record in force at each truth record, by log time (both the run's tick x period)
    at = np.searchsorted(labels["log_time_ns"], truth["log_time_ns"], side="right") - 1
    for key in ("stage", "quadrant", "regen"):
        assert (np.asarray(labels[key])[at] == truth[key]).all(), key


@pytest.mark.parametrize("fd", [False, True])
def test_a_runs_frame_records_hold_what_its_bus_can_carry(tmp_path: Path, fd: bool) -> None:
    """A run on a classic CAN bus logs frame records of 8 data bytes; on a CAN FD bus (the plan's
    bus: fd: true) of 64. The frames read back the same either way."""
    import numpy as np

    plan = write_plan(tmp_path, "width")
    if fd:
        plan.write_text(plan.read_text().replace("seed: 1\n", "seed: 1\nbus: {fd: true}\n"))
    assert main(["run", str(plan), "--log-dir", str(tmp_path / "logs"), "--quiet"]) == 0
    (path,) = (tmp_path / "logs").glob("*.mcap")
    fr = open_log(path).frames()
    assert fr.dtype["data"].shape == ((64,) if fd else (8,))
    assert len(fr) > 500 and fr["dlc"].max() == 8 and fr["data"][:, :8].any()
    past = np.arange(fr.dtype["data"].shape[0]) >= fr["dlc"][:, None]
    assert not fr["data"][past].any()  # the bytes past a frame's length are 0


def test_a_classic_can_log_refuses_a_longer_frame_in_one_line(tmp_path: Path, contract) -> None:
    """The frame hook of a log of 8-byte records never cuts a frame short: a CAN FD frame there
    is one LogError naming the log and the frame, and the log closes readable."""
    import can

    obs = LogObserver(tmp_path / "run.mcap", metadata={"plan": "observer"}, attachments={}, contract=contract,
                      clock=RunClock(False, 0.0), fd=False)
    obs.on_frame("rx", can.Message(arbitration_id=0x100, data=bytes(8), timestamp=1.0))
    with pytest.raises(LogError, match=r"^log .*run\.mcap: frame 0x123 of 12 data bytes on a log of classic CAN"):
        obs.on_frame("rx", can.Message(arbitration_id=0x123, data=bytes(12), is_fd=True, timestamp=1.0))
    obs.close()
    assert open_log(tmp_path / "run.mcap").frame_count == 1
