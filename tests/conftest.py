"""Fixtures shared by every test folder; python-can's test/conftest.py is the model.

* ``contract``: the CAN contract dbc/sbw_hil.dbc, loaded once per session (its specs are frozen).
* ``virtual_bus``: a factory of python-can virtual buses on a channel private to the test; every
  bus it opened is shut down at teardown. ``virtual_bus(**kwargs)`` passes python-can's keyword
  arguments (``receive_own_messages=True``, or ``channel=...`` for a channel a plan names);
  ``virtual_bus.channel`` is the private channel; the factory itself is a ``bus_factory`` for
  ``hil.driver.run_closed_loop``.
* ``check_unclosed_virtual_channel`` (autouse): a test that leaves a virtual channel open
  (``can.interfaces.virtual.channels``) errors at its teardown, naming the channel.
* ``no_python_can_config`` (autouse): no test sees the user's python-can configuration. The
  CAN_* environment variables are removed, ``can.util.CONFIG_FILES`` (where python-can 4.6 looks
  for can.conf) is empty and ``can.rc`` too; a child process (``hil`` in a subprocess) gets HOME
  in an empty folder, so ~/can.conf, ~/.can, ~/.canrc are not found (/etc/can.conf cannot be
  hidden from it). A test that wants a configuration sets one: ``monkeypatch.setenv``, or a file
  put into ``can.util.CONFIG_FILES``.

Hypothesis profiles: "default" (100 examples, no deadline: the VM stalls up to 190 ms), "ci"
(the same, derandomized: loaded when the environment variable CI is set) and "fuzz" (many more
examples, for the tests marked ``fuzz``, which take it with ``settings(FUZZ)``; derandomized under
CI too).
"""

from __future__ import annotations

import itertools
import os
import re

import can
import can.util
import pytest
from can.interfaces import virtual
from hypothesis import settings

from hil.contract import load_contract

settings.register_profile("default", max_examples=100, deadline=None)
settings.register_profile("ci", settings.get_profile("default"), derandomize=True)
_BASE = "ci" if os.environ.get("CI") else "default"
settings.register_profile("fuzz", settings.get_profile(_BASE), max_examples=3000)
settings.load_profile(_BASE)

_channel_ids = itertools.count()
_blamed: set[object] = set()  # channels already reported for an earlier test


@pytest.fixture(scope="session")
def contract():
    return load_contract()


class VirtualBusFactory:
    """Opens python-can virtual buses on one channel (default: private to the test) and keeps them."""

    def __init__(self, channel: str) -> None:
        self.channel = channel
        self.opened: list[can.BusABC] = []

    def __call__(self, **kwargs) -> can.BusABC:
        kwargs.setdefault("channel", self.channel)
        bus = can.Bus(interface="virtual", **kwargs)
        self.opened.append(bus)
        return bus

    def shutdown(self) -> None:
        for bus in self.opened:
            bus.shutdown()  # a second shutdown (by the code under test) is a no-op


@pytest.fixture
def virtual_bus(request: pytest.FixtureRequest):
    test = re.sub(r"[^A-Za-z0-9_.-]+", "-", request.node.name)[:48]
    factory = VirtualBusFactory(f"test-{os.getpid()}-{next(_channel_ids)}-{test}")
    yield factory
    factory.shutdown()


@pytest.fixture(scope="session")
def _empty_home(tmp_path_factory: pytest.TempPathFactory):
    return tmp_path_factory.mktemp("home")


@pytest.fixture(autouse=True)
def no_python_can_config(monkeypatch: pytest.MonkeyPatch, _empty_home):
    for name in [n for n in os.environ if n.startswith("CAN_")]:
        monkeypatch.delenv(name)
    monkeypatch.setattr(can.util, "CONFIG_FILES", [])
    monkeypatch.setattr(can, "rc", {})
    monkeypatch.setenv("HOME", str(_empty_home))  # for child processes: they read python-can's own list


@pytest.fixture(autouse=True)
def check_unclosed_virtual_channel():
    """Fail (at teardown) the test that leaves a virtual CAN channel open, as python-can's own
    test suite does; a channel is blamed once, so one leak does not fail every later test."""
    yield
    with virtual.channels_lock:
        _blamed.intersection_update(virtual.channels)  # closed since: blame it again if reopened
        leaked = [c for c in virtual.channels if c not in _blamed]
        _blamed.update(leaked)
    assert not leaked, f"virtual CAN channel(s) left open: {', '.join(map(repr, leaked))}"
