"""One logical channel name per bus (hil.logs.logical_channel, Buses): short enough for every tool
(canplayer and the kernel take at most 15 characters), the python-can channel itself where it
fits, and one bus never under two names."""

from __future__ import annotations

import re

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.logs import Buses, logical_channel
from hil.logs._channels import legacy_bus, log_buses

TOOL_NAME = re.compile(r"[A-Za-z0-9_.-]{1,15}")  # what candump, canplayer and log2asc take as interface


@pytest.mark.parametrize("channel", ["vcan0", "can1", "PCAN_USBBUS1", "a.b-c_d", "x" * 15, "0"])
def test_a_short_plain_name_is_kept(channel: str) -> None:
    assert logical_channel(channel) == channel
    assert logical_channel(channel, 3) == channel


@pytest.mark.parametrize("channel", [
    "sbw-hil-1933d7774b54",  # a run's private virtual bus, 20 characters (issue 13)
    "x" * 16, "", "bench 1", "can0\n", "ff15:7079:7468:6f6e:6465:6d6f:6d63:6173", "kanäl",
    None, 0, 1, ("can0", "can1"), ["can0"],
])
def test_anything_else_is_can_and_the_bus_index(channel: object) -> None:
    assert logical_channel(channel) == "can0"
    assert logical_channel(channel, 2) == "can2"


@pytest.mark.parametrize("index", [-1, 1.0, "1", True, None])
def test_a_bus_index_is_a_whole_number(index: object) -> None:
    with pytest.raises(ValueError, match="bus index"):
        logical_channel("vcan0", index)  # type: ignore[arg-type]


@given(st.one_of(st.text(max_size=24), st.none(), st.integers()), st.integers(0, 99))
def test_every_logical_name_is_one_the_tools_take(channel: object, index: int) -> None:
    name = logical_channel(channel, index)
    assert TOOL_NAME.fullmatch(name)
    assert (name == channel) == (isinstance(channel, str) and TOOL_NAME.fullmatch(channel) is not None)


def test_buses_are_numbered_by_first_appearance_and_never_share_a_name() -> None:
    buses = Buses()
    assert buses.bus("vcan1") == (0, "vcan1")
    assert buses.bus("sbw-hil-1933d7774b54") == (1, "can1")
    assert buses.bus("vcan1") == (0, "vcan1")
    # a later bus whose own name is taken by an earlier one's logical name gets another
    assert buses.bus("can1") == (2, "can2")
    assert buses.bus("a-much-too-long-name") == (3, "can3")
    assert buses.bus(None) == (4, "can4")
    assert buses.bus(("x", 1)) == (5, "can5")
    names = [name for _, name in buses.names.values()]
    assert len(set(names)) == len(names) == 6


def test_buses_of_a_single_bus_log() -> None:
    buses = Buses(single="sbw-hil-1933d7774b54")
    assert buses.bus("can0") == buses.bus("sbw-hil-1933d7774b54") == (0, "can0")
    assert Buses(single="bench107955").bus("can0") == (0, "bench107955")


META_V1_RUN = {"sbw_hil_log": {"format_version": "1", "created_utc": "2026-12-17T12:16:04+00:00"},
               "run": {"plan": "p", "bus": "virtual:sbw-hil-1933d7774b54"}}


def test_format_1_plan_run_logs_are_one_bus() -> None:
    """Format 1 logged a run's sent frames as "can0" and its received ones under the bus name."""
    assert legacy_bus(META_V1_RUN) == "sbw-hil-1933d7774b54"
    assert legacy_bus({**META_V1_RUN, "run": {"bus": "udp_multicast:239.74.163.2"}}) == "239.74.163.2"
    assert log_buses(META_V1_RUN).bus("can0") == (0, "can0")
    # not a plan run, or a later format: frames are named as recorded
    assert legacy_bus({"sbw_hil_log": META_V1_RUN["sbw_hil_log"]}) is None
    assert legacy_bus({**META_V1_RUN, "sbw_hil_log": {"format_version": "2"}}) is None
    assert legacy_bus({"run": META_V1_RUN["run"]}) is None
    assert log_buses({}).bus("sbw-hil-1933d7774b54") == (0, "can0")
    assert log_buses({}).bus("vcan0") == (0, "vcan0")
