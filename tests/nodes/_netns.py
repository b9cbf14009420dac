"""Tests that run inside a network namespace of their own, where no frame can leave the machine.

python-can's udp_multicast sends to the network by default (hop limit 1: the local segment). A test
decorated with `@in_netns` is re-executed in a child process under `unshare -n` (`unshare -rn` when
not root), whose namespace has nothing but a loopback set up for IPv4 multicast:

    ip link set lo up; ip link set lo multicast on; ip route add 239.0.0.0/8 dev lo

Inside, before the test body, the child checks that it is in another namespace than pytest's and
that the namespace has no interface and no route but lo; only then does the body run (with its
`tmp_path`, the one fixture passed on), and every process it starts inherits the namespace. Where
unshare is not permitted the test is skipped with the reason. `port()` is a UDP port for this test
run (from the test's id and the child's pid), so runs that share a namespace do not hear each other.

    python -m tests.nodes._netns MODULE FUNCTION TMP_PATH RESULT_JSON   # the child (used by in_netns)
"""

from __future__ import annotations

import functools
import importlib
import json
import os
import shutil
import socket
import subprocess
import sys
import traceback
import zlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
GROUP = "239.74.163.2"  # python-can's UdpMulticastBus.DEFAULT_GROUP_IPv4, inside 239.0.0.0/8
SETUP = "ip link set lo up && ip link set lo multicast on && ip route add 239.0.0.0/8 dev lo"
_INSIDE = "SBW_HIL_NETNS_OUTER"  # set in the child: the net namespace pytest runs in
_TEST = "SBW_HIL_NETNS_TEST"  # set in the child: the test's node id
WAIT_S = 300.0  # upper bound for a child to finish; never asserted


def _netns_id() -> str:
    return os.readlink("/proc/self/ns/net")


@functools.lru_cache(maxsize=1)
def _unshare() -> tuple[list[str] | None, str]:
    """The unshare command that gives a process a network namespace, or None and why not (probed once)."""
    if not sys.platform.startswith("linux"):
        return None, "network namespaces are Linux only"
    for tool in ("unshare", "ip"):
        if shutil.which(tool) is None:
            return None, f"{tool} not installed (util-linux, iproute2)"
    tried = []
    for cmd in (["unshare", "-n"], ["unshare", "-rn"]) if os.geteuid() == 0 else (["unshare", "-rn"],):
        r = subprocess.run([*cmd, "sh", "-c", SETUP], capture_output=True, text=True, timeout=60, check=False)
        if r.returncode == 0:
            return cmd, ""
        tried.append(f"`{' '.join(cmd)}`: {' '.join(r.stderr.split()) or f'exit {r.returncode}'}")
    return None, "cannot make a network namespace with loopback multicast here: " + "; ".join(tried)


def port() -> int:
    """A UDP port for this test in this run: 20000..59999 from the test's id and this process."""
    return 20000 + zlib.crc32(f"{os.environ.get(_TEST, '')} {os.getpid()}".encode()) % 40000


def routes() -> list[str]:
    """Every IPv4 and IPv6 route of this namespace, all tables, one line each."""
    out = []
    for family in ("-4", "-6"):
        r = subprocess.run(["ip", family, "route", "show", "table", "all"], capture_output=True, text=True,
                           timeout=30, check=True)
        out += [line for line in r.stdout.splitlines() if line.strip()]
    return out


def assert_isolated() -> None:
    """This process is in a namespace of its own whose only interface and only routes are lo."""
    outer = os.environ.get(_INSIDE)
    assert outer and _netns_id() != outer, f"not in a network namespace of its own ({_netns_id()})"
    names = [name for _, name in socket.if_nameindex()]
    assert names == ["lo"], f"interfaces other than lo in the test's namespace: {names}"
    off_lo = [r for r in routes() if " dev lo" not in f" {r} "]
    assert not off_lo, f"routes off lo in the test's namespace: {off_lo}"
    assert any(r.startswith("239.0.0.0/8 dev lo") for r in routes()), routes()


def in_netns(test):
    """Run `test(tmp_path)` in a child process inside a network namespace of its own (above)."""

    @functools.wraps(test)
    def outer(tmp_path: Path) -> None:
        if os.environ.get(_INSIDE):  # already inside (the child imports the module: not reached)
            raise RuntimeError("in_netns test called inside the namespace")
        cmd, why = _unshare()
        if cmd is None:
            pytest.skip(why)
        nodeid = os.environ.get("PYTEST_CURRENT_TEST", test.__qualname__).rsplit(" ", 1)[0]
        result = tmp_path / "netns-result.json"
        child = [*cmd, "sh", "-c", f'{SETUP} && exec "$@"', "netns", sys.executable, "-m", "tests.nodes._netns",
                 test.__module__, test.__qualname__, str(tmp_path), str(result)]
        env = {**os.environ, _INSIDE: _netns_id(), _TEST: nodeid, "PYTHONUNBUFFERED": "1"}
        r = subprocess.run(child, capture_output=True, text=True, cwd=ROOT, env=env, timeout=WAIT_S, check=False)
        (tmp_path / "netns.out").write_text(f"--- stdout\n{r.stdout}--- stderr\n{r.stderr}")
        if not result.exists():
            pytest.fail(f"the namespace's child exited {r.returncode} without a result:\n{r.stdout}{r.stderr}",
                        pytrace=False)
        outcome = json.loads(result.read_text())
        if outcome["outcome"] == "skipped":
            pytest.skip(outcome["detail"])
        if outcome["outcome"] != "passed":
            pytest.fail(f"inside the network namespace:\n{outcome['detail']}", pytrace=False)

    return outer


def _child(module: str, name: str, tmp_path: str, result: str) -> int:
    """Inside the namespace: check the isolation, run the test's body, write its outcome."""
    try:
        assert_isolated()
        getattr(importlib.import_module(module), name).__wrapped__(Path(tmp_path))
        outcome = {"outcome": "passed", "detail": ""}
    except pytest.skip.Exception as e:
        outcome = {"outcome": "skipped", "detail": str(e)}
    except BaseException:  # noqa: BLE001 - reported to the test in pytest's process
        outcome = {"outcome": "failed", "detail": traceback.format_exc()}
    Path(result).write_text(json.dumps(outcome))
    return 0 if outcome["outcome"] != "failed" else 1


if __name__ == "__main__":
    sys.exit(_child(*sys.argv[1:]))
