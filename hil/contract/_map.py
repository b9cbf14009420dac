"""The I/O map: which message and signal of a DBC carries each quantity (hil.contract._quantities),
with the unit conversion, each message's protection and role. With it the plant and the
reference ECUs speak any CAN matrix cantools can read.

    dbc: oem.dbc                       # relative to the map file
    nodes: {plant: VDM, ecu: SBW_ECU}  # the DBC nodes the plant and the ECU are (harness optional)
    messages:
      VDM_Fast:
        role: tick                     # the plant sends it every control period; the ECU answers each
        protection: {profile: P05, data_id: 0x1234}
        signals:
          DcLinkVoltage: bus_voltage
          RotorSpeed: {quantity: motor_speed, unit: rpm}   # the DBC's unit when not given
      SBW_Cmd:
        role: command
        pairing: echo                  # seq_echo carries the tick's counter; "order": the first after it
        ...

Roles: tick (sent by the plant, once per control period: the lockstep clock), command (sent by
the ECU: the answer lockstep waits for), plant_status, ecu_status, control (sent by the harness).
Messages the map leaves out are ignored on receive and never sent. Cycle times and start delays
come from the DBC (GenMsgCycleTime, GenMsgStartDelayTime).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from hil.errors import ContractError, did_you_mean
from hil.units import dimension_of

from ._protect import LAYOUTS, PROFILES, Protection
from ._quantities import QUANTITIES

ROLES = ("tick", "command", "plant_status", "ecu_status", "control")
ROLE_SENDER = {"tick": "plant", "plant_status": "plant", "command": "ecu", "ecu_status": "ecu", "control": "harness"}
PAIRINGS = ("echo", "order")
MAX_MAP_BYTES = 1 << 20


@dataclass(frozen=True)
class Binding:
    """One signal carrying one quantity: signal value = native value * factor."""

    signal: str
    quantity: str
    factor: float = 1.0
    mux: int | None = None  # the multiplexer value whose frames carry the signal
    line: int = 0


@dataclass(frozen=True)
class MappedMessage:
    name: str
    sender: str  # "plant", "ecu" or "harness"
    role: str | None
    protection: Protection
    bindings: tuple[Binding, ...]
    pairing: str | None = None  # command only
    line: int = 0

    def binding(self, quantity: str) -> Binding | None:
        return next((b for b in self.bindings if b.quantity == quantity), None)


@dataclass(frozen=True)
class IoMap:
    path: Path | None  # None: built in code
    dbc: Path
    nodes: dict[str, str]  # "plant" | "ecu" | "harness" -> DBC node name
    messages: tuple[MappedMessage, ...]
    database: Any = field(repr=False, compare=False, default=None)
    dbc_source: bytes = field(repr=False, compare=False, default=b"")  # the DBC's bytes, read once
    source: bytes = field(repr=False, compare=False, default=b"")  # the map's bytes, read once

    def role(self, role: str) -> MappedMessage | None:
        return next((m for m in self.messages if m.role == role), None)

    def sent_by(self, sender: str) -> tuple[MappedMessage, ...]:
        return tuple(m for m in self.messages if m.sender == sender)

    def carrier(self, quantity: str) -> tuple[MappedMessage, Binding] | None:
        for m in self.messages:
            b = m.binding(quantity)
            if b is not None:
                return m, b
        return None


# ---------------------------------------------------------------------------- loading


class _Reader:
    """Walks the composed YAML with line numbers: every error names file, line and key."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.dbc: Path | None = None  # named in errors about what the DBC lacks

    def error(self, node: yaml.Node | None, key: str, problem: str) -> ContractError:
        return self.error_at(node.start_mark.line + 1 if node is not None else 1, key, problem)

    def error_at(self, line: int, key: str, problem: str) -> ContractError:
        return ContractError(f"{self.path}:{line}", f"key {key!r}: {problem}")

    def mapping(self, node: yaml.Node, key: str, allowed: tuple[str, ...]) -> dict[str, tuple[yaml.Node, yaml.Node]]:
        if not isinstance(node, yaml.MappingNode):
            raise self.error(node, key, "expected a mapping")
        out: dict[str, tuple[yaml.Node, yaml.Node]] = {}
        for k, v in node.value:
            name = str(k.value)
            if allowed and name not in allowed:
                raise self.error(k, f"{key}.{name}" if key else name,
                                 f"unknown key{did_you_mean(name, allowed)} (one of {', '.join(allowed)})")
            if name in out:
                raise self.error(k, f"{key}.{name}" if key else name, "given twice")
            out[name] = (k, v)
        return out

    def scalar(self, node: yaml.Node, key: str) -> Any:
        if not isinstance(node, yaml.ScalarNode):
            raise self.error(node, key, "expected a single value")
        return yaml.safe_load(yaml.serialize(node))

    def text(self, node: yaml.Node, key: str) -> str:
        v = self.scalar(node, key)
        if not isinstance(v, str) or not v:
            raise self.error(node, key, f"expected a name, found {v!r}")
        return v

    def integer(self, node: yaml.Node, key: str, lo: int, hi: int) -> int:
        v = self.scalar(node, key)
        if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
            raise self.error(node, key, f"expected an integer in {lo}..{hi}, found {v!r}")
        return v


def load_map(path: str | Path, dbc: str | Path | None = None) -> IoMap:
    """Load and check an I/O map against its DBC (the map's `dbc:`, or `dbc` given here)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise ContractError(path, e.strerror or str(e)) from None
    if len(raw) > MAX_MAP_BYTES:
        raise ContractError(path, f"{len(raw)} bytes: a map is at most {MAX_MAP_BYTES} bytes")
    try:
        root = yaml.compose(raw.decode("utf-8"), Loader=yaml.SafeLoader)
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        raise ContractError(path, " ".join(str(e).split())) from None
    r = _Reader(path)
    if root is None:
        raise ContractError(path, "empty map")
    top = r.mapping(root, "", ("dbc", "nodes", "messages"))
    for needed in ("nodes", "messages"):
        if needed not in top:
            raise r.error(root, needed, "missing")
    dbc_path = Path(dbc) if dbc is not None else None
    if dbc_path is None:
        if "dbc" not in top:
            raise r.error(root, "dbc", "missing (or give the DBC with --dbc)")
        dbc_path = (path.parent / r.text(top["dbc"][1], "dbc")).resolve()
    db, dbc_source = _load_dbc(dbc_path)
    r.dbc = dbc_path
    nodes = _nodes(r, top["nodes"][1], db)
    messages = tuple(_message(r, k, v, db, nodes) for k, v in top["messages"][1].value) \
        if isinstance(top["messages"][1], yaml.MappingNode) else ()
    if not messages:
        raise r.error(top["messages"][1], "messages", "expected a mapping of DBC message names")
    iomap = IoMap(path, dbc_path, nodes, messages, db, dbc_source, raw)
    _check_whole(r, iomap, top["messages"][1])
    return iomap


def _load_dbc(path: Path) -> tuple[Any, bytes]:
    """The DBC read once (its bytes are what a run logs) and parsed by cantools, strict."""
    import cantools

    if not path.is_file():
        raise ContractError(path, "file not found" if not path.exists() else "not a file")
    try:
        source = path.read_bytes()
        db = cantools.database.load_string(source.decode("cp1252"), database_format="dbc", strict=True)
    except cantools.database.Error as e:  # 'DBC: "Invalid syntax at line N, column M: ..."'
        raise ContractError(path, " ".join(str(e).split())) from None
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError, IndexError) as e:
        raise ContractError(path, f"{type(e).__name__}: {e}") from None
    return db, source


def _nodes(r: _Reader, node: yaml.Node, db: Any) -> dict[str, str]:
    m = r.mapping(node, "nodes", ("plant", "ecu", "harness"))
    known = [n.name for n in db.nodes]
    out = {}
    for role in ("plant", "ecu", "harness"):
        if role not in m:
            if role == "harness":
                continue
            raise r.error(node, f"nodes.{role}", "missing")
        name = r.text(m[role][1], f"nodes.{role}")
        if name not in known:
            raise r.error(m[role][1], f"nodes.{role}", f"no DBC node {name!r}{did_you_mean(name, known)}")
        out[role] = name
    return out


def _message(r: _Reader, knode: yaml.Node, vnode: yaml.Node, db: Any, nodes: dict[str, str]) -> MappedMessage:
    name = str(knode.value)
    key = f"messages.{name}"
    try:
        msg = db.get_message_by_name(name)
    except KeyError:
        known = [m.name for m in db.messages]
        raise r.error(knode, key, f"no message {name!r} in {r.dbc}{did_you_mean(name, known)}") from None
    m = r.mapping(vnode, key, ("role", "pairing", "protection", "signals"))
    senders = [role for role, dbc_node in nodes.items() if dbc_node in msg.senders]
    if len(senders) != 1:
        raise r.error(knode, key, f"sent by {', '.join(msg.senders) or 'no node'} in the DBC, not by exactly "
                                  f"one of the mapped nodes ({', '.join(f'{k} = {v}' for k, v in nodes.items())})")
    sender = senders[0]
    role = None
    if "role" in m:
        role = r.text(m["role"][1], f"{key}.role")
        if role not in ROLES:
            raise r.error(m["role"][1], f"{key}.role", f"unknown role {role!r}{did_you_mean(role, ROLES)} "
                                                       f"(one of {', '.join(ROLES)})")
        if ROLE_SENDER[role] != sender:
            raise r.error(m["role"][1], f"{key}.role", f"a {role} message is sent by the {ROLE_SENDER[role]}, "
                                                       f"{name} by the {sender} ({msg.senders[0]})")
    pairing = None
    if "pairing" in m:
        if role != "command":
            raise r.error(m["pairing"][0], f"{key}.pairing", "only the command message pairs with the tick")
        pairing = r.text(m["pairing"][1], f"{key}.pairing")
        if pairing not in PAIRINGS:
            raise r.error(m["pairing"][1], f"{key}.pairing", f"expected one of {', '.join(PAIRINGS)}, found {pairing!r}")
    elif role == "command":
        pairing = "order"
    protection = _protection(r, m["protection"][1], f"{key}.protection", msg) if "protection" in m else Protection()
    if "signals" not in m:
        raise r.error(vnode, f"{key}.signals", "missing: the signals that carry quantities")
    bindings = _bindings(r, m["signals"][1], f"{key}.signals", msg, sender, protection)
    return MappedMessage(name, sender, role, protection, bindings, pairing, knode.start_mark.line + 1)


def _protection(r: _Reader, node: yaml.Node, key: str, msg: Any) -> Protection:
    if isinstance(node, yaml.ScalarNode):
        v = r.scalar(node, key)
        if v == "none":
            return Protection()
        raise r.error(node, key, f"expected none, {{counter: SIGNAL}} or {{profile: P01..P11, ...}}, found {v!r}")
    m = r.mapping(node, key, ("profile", "counter", "crc", "data_id", "data_id_list", "offset", "data_id_mode"))
    sigs = {s.name: s for s in msg.signals}

    def signal(k: str) -> Any:
        name = r.text(m[k][1], f"{key}.{k}")
        if name not in sigs:
            raise r.error(m[k][1], f"{key}.{k}", f"no signal {name!r} in {msg.name}{did_you_mean(name, sigs)}")
        s = sigs[name]
        if s.byte_order != "little_endian" or s.is_signed:
            raise r.error(m[k][1], f"{key}.{k}", f"{name} must be an unsigned Intel signal to carry a {k}")
        return s

    if "profile" not in m:
        if set(m) != {"counter"}:
            raise r.error(node, key, "without a profile the only protection is {counter: SIGNAL}")
        c = signal("counter")
        return Protection("counter", counter_start=c.start, counter_bits=c.length)
    profile = r.text(m["profile"][1], f"{key}.profile")
    if profile not in PROFILES:
        raise r.error(m["profile"][1], f"{key}.profile", f"unknown profile {profile!r}{did_you_mean(profile, PROFILES)} "
                                                         f"(one of {', '.join(PROFILES)})")
    kw: dict[str, Any] = {}
    if "data_id" in m:
        kw["data_id"] = r.integer(m["data_id"][1], f"{key}.data_id", 0, 0xFFFFFFFF if profile in ("P04", "P07")
                                  else 0xFFFF)
    if "data_id_list" in m:
        items = m["data_id_list"][1]
        if not isinstance(items, yaml.SequenceNode) or len(items.value) != 16:
            raise r.error(items, f"{key}.data_id_list", "expected a list of 16 bytes")
        kw["data_id_list"] = bytes(r.integer(x, f"{key}.data_id_list", 0, 255) for x in items.value)
    if profile == "P02" and "data_id_list" not in kw:
        text = _dbc_attr(msg, "E2E_DataIDList")
        try:
            kw["data_id_list"] = bytes.fromhex(text) if isinstance(text, str) and len(text) == 32 else b""
        except ValueError:
            kw["data_id_list"] = b""
        if not kw["data_id_list"]:
            raise r.error(node, f"{key}.data_id_list", f"P02 needs a 16-byte DataIDList (here or as the DBC's "
                                                       f"E2E_DataIDList attribute of {msg.name})")
    if profile != "P02" and "data_id" not in kw:
        raise r.error(node, f"{key}.data_id", f"{profile} needs a data_id")
    if "offset" in m:
        kw["offset"] = r.integer(m["offset"][1], f"{key}.offset", 0, 63)
    if "data_id_mode" in m:
        kw["data_id_mode"] = r.text(m["data_id_mode"][1], f"{key}.data_id_mode")
        modes = ("both", "alt", "low", "nibble") if profile == "P01" else ("both", "nibble") if profile == "P11" else ()
        if kw["data_id_mode"] not in modes:
            raise r.error(m["data_id_mode"][1], f"{key}.data_id_mode",
                          f"{profile} takes {', '.join(modes) or 'no data_id_mode'}, found {kw['data_id_mode']!r}")
    if ("crc" in m) != ("counter" in m):
        raise r.error(node, key, "a custom layout names both its crc and its counter signal")
    if "crc" in m:
        crc, counter = signal("crc"), signal("counter")
        if crc.length not in (8, 16, 32):
            raise r.error(m["crc"][1], f"{key}.crc", f"a CRC signal is 8, 16 or 32 bits, {crc.name} has {crc.length}")
        if kw.get("data_id", 0) > 0xFFFF:
            raise r.error(m["data_id"][1], f"{key}.data_id", "a custom layout's CRC covers a 16-bit data ID")
        kw.update(crc_start=crc.start, crc_bits=crc.length, counter_start=counter.start, counter_bits=counter.length)
    p = Protection(profile, **kw)
    size = p.header_bytes()
    if p.offset + size > msg.length:
        raise r.error(node, key, f"{profile}'s header ({size} bytes at byte {p.offset}) does not fit "
                                 f"{msg.name}'s {msg.length} bytes")
    return p


def _dbc_attr(msg: Any, name: str) -> object | None:
    attrs = getattr(getattr(msg, "dbc", None), "attributes", None) or {}
    attr = attrs.get(name)
    return None if attr is None else attr.value


def _bindings(r: _Reader, node: yaml.Node, key: str, msg: Any, sender: str, prot: Protection) -> tuple[Binding, ...]:
    sigs = {s.name: s for s in msg.signals}
    if not isinstance(node, yaml.MappingNode):
        raise r.error(node, key, "expected a mapping SIGNAL: quantity")
    out = []
    for knode, vnode in node.value:
        sname = str(knode.value)
        skey = f"{key}.{sname}"
        if sname not in sigs:
            raise r.error(knode, skey, f"no signal {sname!r} in {msg.name} of {r.dbc}{did_you_mean(sname, sigs)}")
        if isinstance(vnode, yaml.ScalarNode):
            qname, unit, mux = r.text(vnode, skey), None, None
        else:
            mm = r.mapping(vnode, skey, ("quantity", "unit", "mux"))
            if "quantity" not in mm:
                raise r.error(vnode, f"{skey}.quantity", "missing")
            qname = r.text(mm["quantity"][1], f"{skey}.quantity")
            unit = r.text(mm["unit"][1], f"{skey}.unit") if "unit" in mm else None
            mux = r.integer(mm["mux"][1], f"{skey}.mux", 0, 1 << 32) if "mux" in mm else None
        out.append(_binding(r, knode, vnode, skey, sigs[sname], qname, unit, mux, msg, sender, prot))
    return tuple(out)


def _binding(r: _Reader, knode: yaml.Node, vnode: yaml.Node, key: str, sig: Any, qname: str, unit: str | None,
             mux: int | None, msg: Any, sender: str, prot: Protection) -> Binding:
    q = QUANTITIES.get(qname)
    if q is None:
        raise r.error(vnode, key, f"unknown quantity {qname!r}{did_you_mean(qname, QUANTITIES)}")
    if q.sender != sender:
        raise r.error(vnode, key, f"{qname} is sent by the {q.sender}, {msg.name} by the {sender}")
    factor = _factor(r, vnode, key, unit if unit is not None else (sig.unit or ""), q, qname)
    lo, hi = sorted((q.low * factor, q.high * factor))
    s_lo = sig.minimum if sig.minimum is not None else _raw_limit(sig, low=True)
    s_hi = sig.maximum if sig.maximum is not None else _raw_limit(sig, low=False)
    if s_lo > lo + 1e-9 * max(1.0, abs(lo)) or s_hi < hi - 1e-9 * max(1.0, abs(hi)):
        raise r.error(knode, key, f"{sig.name} [{s_lo:g}|{s_hi:g}] {sig.unit or ''} is too narrow for {qname} "
                                  f"({q.low:g}..{q.high:g} {q.unit} = {lo:g}..{hi:g})")
    if sig.multiplexer_ids and mux is None:
        mux = sig.multiplexer_ids[0] if len(sig.multiplexer_ids) == 1 else None
    if sig.multiplexer_ids and mux not in sig.multiplexer_ids:
        raise r.error(vnode, key, f"{sig.name} is in the frames with multiplexer {sig.multiplexer_ids}, give mux:")
    return Binding(sig.name, qname, factor, mux, knode.start_mark.line + 1)


def _factor(r: _Reader, node: yaml.Node, key: str, unit: str, q: Any, qname: str) -> float:
    """signal value per native value: 1.0 for the same unit (exactly, so values pass bit for bit).
    A ratio in "-" (brake_duty) is a fraction: a signal in % carries 100 times it."""
    plain = ("", "-", "1")
    native = q.unit
    if unit == native or (unit in plain and native in plain):
        return 1.0
    a = dimension_of(unit)
    b = (q.dimension, 1.0) if native in plain and q.dimension == "ratio" else dimension_of(native)
    if a is None or b is None or a[0] != b[0]:
        raise r.error(node, key, f"unit {unit!r} does not convert to {q.name}'s {native!r}")
    return b[1] / a[1]


def _raw_limit(sig: Any, low: bool) -> float:
    bits = sig.length
    raw = (-(1 << (bits - 1)) if low else (1 << (bits - 1)) - 1) if sig.is_signed else (0 if low else (1 << bits) - 1)
    return raw * sig.scale + sig.offset


def _check_whole(r: _Reader, iomap: IoMap, node: yaml.Node) -> None:
    """What a map must hold as a whole: each quantity bound once, one tick and one command."""
    seen: dict[str, str] = {}
    for m in iomap.messages:
        for b in m.bindings:
            if b.quantity in seen and b.quantity != "plant_state":  # the state goes in tick and status
                raise r.error_at(b.line, f"messages.{m.name}.signals.{b.signal}",
                                 f"{b.quantity} is bound twice ({seen[b.quantity]} and {m.name}.{b.signal})")
            seen.setdefault(b.quantity, f"{m.name}.{b.signal}")
    for role in ("tick", "command"):
        if sum(m.role == role for m in iomap.messages) != 1:
            raise r.error(node, "messages", f"exactly one message needs role: {role}")
    # the plant applies the request with the command it answers, so only the command may carry it
    req = iomap.carrier("brake_request")
    if req is not None and req[0].role != "command":
        raise r.error_at(req[1].line, f"messages.{req[0].name}.signals.{req[1].signal}",
                         "brake_request belongs in the command message (role: command), which the plant applies")
    for needed in ("bus_voltage", "current_q", "motor_speed", "steer_angle", "command_mode"):
        if needed not in seen:
            raise r.error(node, "messages", f"no signal carries {needed}, which every run needs")
    cmd = iomap.role("command")
    if cmd is not None and cmd.pairing == "echo" and cmd.binding("seq_echo") is None:
        raise r.error(node, f"messages.{cmd.name}.pairing", "pairing by echo needs a signal bound to seq_echo")
    tick = iomap.role("tick")
    if cmd is not None and cmd.pairing == "echo" and tick is not None and tick.protection.modulus == 0:
        raise r.error(node, f"messages.{tick.name}.protection", "pairing by echo needs a counter in the tick")
    if cmd is not None and cmd.pairing == "echo" and tick is not None:
        b = cmd.binding("seq_echo")
        sig = iomap.database.get_message_by_name(cmd.name).get_signal_by_name(b.signal)
        top = sig.maximum if sig.maximum is not None else _raw_limit(sig, low=False)
        last = tick.protection.modulus - 1
        if top < last * b.factor:
            raise r.error_at(b.line, f"messages.{cmd.name}.signals.{b.signal}",
                             f"{b.signal} (up to {top:g}) cannot echo {tick.name}'s counter 0..{last} "
                             f"({tick.protection.kind})")


__all__ = ["Binding", "IoMap", "LAYOUTS", "MappedMessage", "PAIRINGS", "ROLES", "load_map"]
