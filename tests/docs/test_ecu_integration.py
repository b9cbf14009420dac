"""docs/ecu-integration.md tested as its reader would use it: the worked-example ECU, copied from
the page, passes the main plan as an external controller and serves a second run; the page's
example matrix and map load and run the main plan; the page's CRC and DataIDLists are the DBC's."""

from __future__ import annotations

import importlib.util
import os
import re
import threading
from pathlib import Path

import pytest

from hil.contract import ContractError, load_contract
from hil.plans import RunOptions, load_plan, run_plan

ROOT = Path(__file__).resolve().parents[2]
PAGE = ROOT / "docs" / "ecu-integration.md"
MAIN_PLAN = ROOT / "test_plans" / "return_to_center.yaml"


def _block(first_line: str) -> str:
    """The page's fenced code block whose first line starts with `first_line`."""
    blocks = [b for b in re.findall(r"^```[a-z]*\n(.*?)^```", PAGE.read_text(), re.DOTALL | re.MULTILINE)
              if b.startswith(first_line)]
    assert len(blocks) == 1, f"{PAGE}: {len(blocks)} blocks start with {first_line!r}"
    return blocks[0]


def _page_ecu(tmp_path: Path):
    path = tmp_path / "minimal_ecu.py"
    path.write_text(_block('"""A minimal ECU for sbw-hil'))
    spec = importlib.util.spec_from_file_location("minimal_ecu", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_pages_crc_and_data_id_lists_are_the_contracts(tmp_path, contract):
    from e2e.p02 import e2e_p02_protect

    ecu = _page_ecu(tmp_path)
    for spec in contract.messages:
        if spec.frame_id in ecu.IDS:
            assert ecu.IDS[spec.frame_id] == spec.data_id_list, spec.name
    assert ecu.crc8h2f(b"123456789") == 0xDF
    for n in range(2, 9):
        for c in range(16):
            frame = bytearray(os.urandom(n))
            frame[1] = (frame[1] & 0xF0) | c
            want = bytearray(frame)
            e2e_p02_protect(want, ecu.IDS[0x101], increment_counter=False)
            assert ecu.frame(0x101, int.from_bytes(bytes([0, frame[1] & 0xF0, *frame[2:]]), "little"), n, c).data == want


def test_the_pages_ecu_passes_the_main_plan_and_serves_a_second_run(tmp_path, virtual_bus):
    ecu_module = _page_ecu(tmp_path)
    stop = threading.Event()
    bus = virtual_bus()

    def serve() -> None:
        ecu = ecu_module.Ecu()
        ecu.reset()
        while not stop.is_set():
            msg = bus.recv(0.05)
            if msg is not None:
                ecu.handle(msg, bus)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    opts = RunOptions(interface="virtual", channel=virtual_bus.channel, controller="external", log_dir=None)
    try:
        (out,) = run_plan(load_plan(MAIN_PLAN), opts).runs
        assert out.verdict == "pass", [(r.name, r.status, r.value) for r in out.results]
        assert out.metrics["u_dc_max"] < 13.0 and out.metrics["frames_rx"] == 4400
        # the same ECU, a second run (the run protocol): every period answered at once
        short = tmp_path / "short.yaml"
        short.write_text("name: short\nduration: 0.3 s\nscenario:\n  speed: 30 km/h\n  steering:\n"
                         "    - {hold: 0.1 s}\n    - {ramp_to: 2 deg, over: 0.2 s}\n"
                         "assertions:\n  - {metric: cmd_missed, equals: 0}\n  - {metric: lockstep_timeouts, equals: 0}\n")
        (again,) = run_plan(load_plan(short), opts).runs
        assert again.verdict == "pass", [(r.name, r.status, r.value) for r in again.results]
    finally:
        stop.set()
        thread.join(5)


def _page_matrix(tmp_path: Path, dbc_sub: tuple[str, str] = ("", "")) -> Path:
    dbc = _block('VERSION ""')
    (tmp_path / "oem.dbc").write_text(dbc.replace(*dbc_sub) if dbc_sub[0] else dbc)
    (tmp_path / "oem.map.yaml").write_text(_block("# oem.map.yaml"))
    return tmp_path / "oem.map.yaml"


def test_the_pages_example_matrix_runs_the_main_plan(tmp_path):
    contract = load_contract(None, _page_matrix(tmp_path))
    assert {m.name: m.role for m in contract.messages} == {"VDM_Fast": "tick", "SBW_Cmd": "command",
                                                          "VDM_Slow": None}
    plan = tmp_path / "plan.yaml"
    plan.write_text(MAIN_PLAN.read_text().replace("{max: SteerAngle,", "{max: steer_angle,"))
    (out,) = run_plan(load_plan(plan), RunOptions(log_dir=None), contract=contract).runs
    assert out.verdict == "pass", [(r.name, r.status, r.value) for r in out.results]


def test_the_pages_map_error_is_what_the_loader_says(tmp_path):
    """The page quotes the error of an IqRef too narrow for current_q_ref: it is the loader's."""
    quoted = re.search(r"hil dbc: error: (oem\.map\.yaml:\d+: key .*)", PAGE.read_text()).group(1)
    narrow = ('SG_ IqRef : 40|16@1- (0.002,0) [-65.536|65.534]', 'SG_ IqRef : 40|16@1- (0.001,0) [-32.768|32.767]')
    with pytest.raises(ContractError) as e:
        load_contract(None, _page_matrix(tmp_path, narrow))
    assert str(e.value) == f"{tmp_path}/{quoted}"
