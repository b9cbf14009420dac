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


def _conf(path, text):
    path.write_text(text)
    return path


def test_bus_settings_read_python_can_s_configuration_as_load_config_does(tmp_path, monkeypatch):
    """Key by key the values can.util.load_config gives, each with its source: CAN_INTERFACE over
    CAN_CONFIG, a context's variables and section over the plain ones and [default], a later config
    file over an earlier one, the legacy bustype; the caller's layers first."""
    from hil.contract import BusSetting, bus_settings

    first = _conf(tmp_path / "first.conf", "[default]\ninterface = pcan\nchannel = first\nport = 1\n"
                                           "[bench]\nbitrate = 250000\n")
    later = _conf(tmp_path / "later.conf", "[default]\nchannel = later\napp_name = sbw-hil\n")
    monkeypatch.setattr(can.util, "CONFIG_FILES", [str(first), str(tmp_path / "missing.conf"), str(later)])
    monkeypatch.setenv("CAN_CONFIG", '{"interface": "kvaser", "hop_limit": 0, "port": 43113}')
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL_bench", "7")
    for context in (None, "bench"):
        got = bus_settings(context=context)
        assert {k: s.typed for k, s in got.items()} == dict(can.util.load_config(context=context))
    got = bus_settings(context="bench")
    assert str(got["interface"]) == "CAN_INTERFACE=virtual (environment)"
    assert str(got["channel"]) == "CAN_CHANNEL_bench=7 (environment)" and got["channel"].typed == 7
    assert str(got["port"]) == "port=43113 in CAN_CONFIG (environment)"
    assert str(got["bitrate"]) == f"bitrate = 250000 in {first} [bench] (config file)"
    assert str(got["app_name"]) == f"app_name = sbw-hil in {later} [default] (config file)"
    assert bus_settings()["channel"].spelled == f"channel = later in {later} [default]"
    flag = {"channel": BusSetting("channel", "vcan1", "flag", "--channel vcan1")}
    assert bus_settings(flag)["channel"].source == "flag"
    assert set(bus_settings(flag, ignore_config=True)) == {"channel"}
    monkeypatch.delenv("CAN_INTERFACE")
    monkeypatch.delenv("CAN_CONFIG")
    _conf(first, "[default]\nbustype = socketcan\n")
    assert str(bus_settings()["interface"]) == f"bustype = socketcan in {first} [default] (config file)"
    assert bus_settings()["interface"].typed == can.util.load_config()["interface"] == "socketcan"


@pytest.mark.parametrize("env, conf, needle", [
    ({"CAN_INTERFACE": "virtul"}, None, "CAN_INTERFACE=virtul (environment): unknown interface 'virtul'; "
                                        "did you mean 'virtual'?"),
    ({"CAN_CONFIG": '{"interface": "socketcn"}'}, None, "interface=socketcn in CAN_CONFIG (environment): unknown "
                                                        "interface 'socketcn'; did you mean 'socketcan'?"),
    ({}, "[default]\ninterface = virtul\n", "interface = virtul in {conf} [default] (config file): unknown "
                                            "interface 'virtul'; did you mean 'virtual'?"),
    ({"CAN_BITRATE": "fast"}, None, "CAN_BITRATE=fast (environment): expected a positive whole number of bit/s"),
    ({"CAN_CONFIG": "{port: 1}"}, None, "CAN_CONFIG={port: 1} (environment): python-can reads it as JSON"),
    ({"CAN_CONFIG": "[1]"}, None, "CAN_CONFIG=[1] (environment): expected a JSON object"),
    ({}, "interface = virtual\n", "{conf} (config file): python-can cannot read it: File contains no section"),
])
def test_a_bad_setting_is_one_line_naming_its_source_also_from_open_bus(tmp_path, monkeypatch, env, conf, needle):
    """bus_settings and open_bus() (interface left to python-can) say which setting, where, what is
    wrong, with the did-you-mean an explicit interface gets; python-can itself said "no interface configured"."""
    from hil.contract import BusConfigError, bus_settings

    for k, v in env.items():
        monkeypatch.setenv(k, v)
    if conf is not None:
        monkeypatch.setattr(can.util, "CONFIG_FILES", [str(_conf(tmp_path / "can.conf", conf))])
    needle = needle.replace("{conf}", str(tmp_path / "can.conf"))
    with pytest.raises(BusConfigError) as exc:
        bus_settings()
    assert needle in str(exc.value) and "\n" not in str(exc.value)
    assert isinstance(exc.value, BusError) and exc.value.exit_status == 2
    with pytest.raises(BusConfigError) as exc:
        open_bus()
    assert needle in str(exc.value)
