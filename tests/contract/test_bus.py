"""Opening a bus (hil.contract.open_bus): python-can's configuration, errors in one line."""

from __future__ import annotations

import can
import pytest

from hil.contract import BusError, open_bus


def test_open_bus_errors_are_one_line(monkeypatch):
    with pytest.raises(BusError, match="did you mean 'socketcan'") as exc:
        open_bus("socketcn", "vcan0")
    assert "\n" not in str(exc.value) and "socketcn" in str(exc.value) and "vcan0" in str(exc.value)
    with pytest.raises(BusError, match="bitrate"):
        open_bus("virtual", "x", bitrate=-5)
    monkeypatch.delenv("CAN_INTERFACE", raising=False)
    monkeypatch.delenv("CAN_CHANNEL", raising=False)
    monkeypatch.setattr(can.util, "CONFIG_FILES", [])
    monkeypatch.setattr(can, "rc", {})
    with pytest.raises(BusError, match="no interface configured"):
        open_bus()
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "sbw-hil-env")
    bus = open_bus()  # python-can's own configuration: environment variables
    try:
        assert "sbw-hil-env" in bus.channel_info
    finally:
        bus.shutdown()
