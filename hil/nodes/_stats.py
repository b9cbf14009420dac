"""Counters of the nodes. What each E2E total counts is defined once, in hil.contract (E2ECounts)."""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from hil.contract import E2ECounts, e2e_error_count, total

from ._pacing import PacingStats

_E2E_KINDS = ("wrong_crc", "repeated", "wrong_sequence", "ok_some_lost", "lost", "timeouts")


def _e2e_by_kind(counts: dict[str, E2ECounts]) -> dict[str, int]:
    t = total(counts.values())
    return {k: getattr(t, k) for k in _E2E_KINDS}


@dataclass
class PlantStats:
    """Counters of one plant node. frames_tx + frames_rx = frames seen by frame_hook."""

    periods: int = 0
    frames_tx: int = 0
    frames_rx: int = 0
    tx_errors: int = 0  # bus.send raised (frame lost)
    own_id_rx: int = 0  # frames with an ID this node sends (own echo or an impostor): not received
    unexpected_ids: int = 0
    ignored_rx: int = 0  # frames of DBC messages the I/O map leaves out (ignored on receive)
    bad_dlc: int = 0
    remote_frames: int = 0
    error_frames: int = 0
    stale_commands: int = 0  # E2E-valid EcuCommand whose SeqEcho answers another PlantFast (lockstep)
    cmd_missed: int = 0  # periods run without a valid command for them (PlantStatus.CmdTimeoutCount)
    cmd_timeouts: int = 0  # episodes of cmd_timeout_periods consecutive missed periods
    safe_state_entries: int = 0
    safe_state_periods: int = 0
    lockstep_timeouts: int = 0
    faults_injected: int = 0
    e2e: dict[str, E2ECounts] = field(default_factory=dict)  # per received message
    cmd_latency: tuple[int, ...] = ()  # realtime: commands used, by age in ticks (SeqEcho lag)
    pacing: PacingStats | None = None

    def e2e_errors(self) -> dict[str, int]:
        """E2E receiver outcomes summed over the received messages, by kind."""
        return _e2e_by_kind(self.e2e)

    @property
    def e2e_error_count(self) -> int:
        """The plant's receivers' E2E errors (hil.contract.e2e_error_count): what
        PlantStatus.E2eErrorCount carries, the `e2e_errors_plant` metric."""
        return e2e_error_count(self.e2e.values())

    def as_dict(self) -> dict[str, object]:
        out: dict[str, object] = {f.name: getattr(self, f.name) for f in fields(self)
                                  if f.name not in ("e2e", "pacing", "cmd_latency")}
        out["e2e"] = {name: c.as_dict() for name, c in self.e2e.items()}
        out["e2e_errors"] = self.e2e_errors()
        out["cmd_latency"] = list(self.cmd_latency)
        out["pacing"] = self.pacing.as_dict() if self.pacing else None
        return out

    def summary(self) -> str:
        e = self.e2e_errors()
        lines = [
            f"plant: {self.periods} periods, frames tx {self.frames_tx} rx {self.frames_rx}"
            f" (tx errors {self.tx_errors}, own-id {self.own_id_rx})",
            f"  rx errors: unexpected id {self.unexpected_ids}, bad dlc {self.bad_dlc}, remote "
            f"{self.remote_frames}, error frames {self.error_frames}; E2E: wrong crc {e['wrong_crc']}, "
            f"repeated {e['repeated']}, wrong sequence {e['wrong_sequence']}, some lost "
            f"{e['ok_some_lost']} (lost {e['lost']}), timeouts {e['timeouts']}",
            f"  commands: missed periods {self.cmd_missed}, stale {self.stale_commands}, timeouts "
            f"{self.cmd_timeouts}, lockstep timeouts {self.lockstep_timeouts}; safe state entries "
            f"{self.safe_state_entries} ({self.safe_state_periods} periods); faults injected "
            f"{self.faults_injected}",
        ]
        if self.pacing is not None:
            lines.append("  " + self.pacing.summary())
        return "\n".join(lines)


@dataclass
class EcuStats:
    frames_rx: int = 0
    frames_tx: int = 0
    tx_errors: int = 0
    answered: int = 0  # PlantFast frames answered (the ECU's ticks)
    own_id_rx: int = 0
    unexpected_ids: int = 0
    ignored_rx: int = 0  # frames of DBC messages the I/O map leaves out (ignored on receive)
    bad_dlc: int = 0
    remote_frames: int = 0
    error_frames: int = 0
    plant_safe_state_frames: int = 0  # PlantFast frames reporting PlantState safe_state
    plant_fault_flags: int = 0  # OR of every valid PlantStatus.FaultFlags seen
    e2e: dict[str, E2ECounts] = field(default_factory=dict)

    def e2e_errors(self) -> dict[str, int]:
        """E2E receiver outcomes summed over the received messages, by kind."""
        return _e2e_by_kind(self.e2e)

    @property
    def e2e_error_count(self) -> int:
        """The ECU's receivers' E2E errors (hil.contract.e2e_error_count): `e2e_errors_ecu`."""
        return e2e_error_count(self.e2e.values())

    def as_dict(self) -> dict[str, object]:
        out: dict[str, object] = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "e2e"}
        out["e2e"] = {n: c.as_dict() for n, c in self.e2e.items()}
        out["e2e_errors"] = self.e2e_errors()
        return out

    def summary(self) -> str:
        e = self.e2e_errors()
        return (
            f"ecu: answered {self.answered} PlantFast, frames rx {self.frames_rx} tx {self.frames_tx}"
            f" (tx errors {self.tx_errors}, own-id {self.own_id_rx})\n"
            f"  rx errors: unexpected id {self.unexpected_ids}, bad dlc {self.bad_dlc}; E2E: wrong crc "
            f"{e['wrong_crc']}, repeated {e['repeated']}, wrong sequence {e['wrong_sequence']}, some lost "
            f"{e['ok_some_lost']} (lost {e['lost']}), timeouts {e['timeouts']}\n"
            f"  plant: {self.plant_safe_state_frames} PlantFast in safe state, FaultFlags seen "
            f"0x{self.plant_fault_flags:04x}"
        )
