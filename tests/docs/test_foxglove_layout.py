"""docs/foxglove-layout.json, the layout docs/live.md tells the reader to import: a Foxglove /
Lichtblick layout (configById and a mosaic of panel ids) whose every panel is laid out and known,
whose message paths name topics and fields the harness writes (the plant's truth, the contract's
signals, the labels) and whose reference line is the braking-chopper threshold of the parameters."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

import hil.logs
from hil.contract import load_contract
from hil.logs import TOPIC_DECODED_PREFIX, TOPIC_ECU_STATUS, TOPIC_TRUTH
from plant_rt.params import parameter_set
from plant_rt.plant import Plant

ROOT = Path(__file__).resolve().parents[2]
LAYOUT = ROOT / "docs" / "foxglove-layout.json"
PANEL_TYPES = {"Plot", "StateTransitions", "RosOut", "RawMessages"}  # RosOut: the Log panel's id in both tools
LABEL_FIELDS = {"t", "stage", "stage_name", "quadrant", "quadrant_name", "regen"}  # docs/logs.md, /plant/labels
MODIFIERS = {"rad2deg", "deg2rad", "abs", "negative"}  # the message-path math modifiers both tools share
# not (yet) exported by hil.logs: events as foxglove.Log come with the log writer's rewrite
TOPIC_LOG = getattr(hil.logs, "TOPIC_LOG", "/log")
TOPIC_LABELS = getattr(hil.logs, "TOPIC_LABELS", "/plant/labels")


@pytest.fixture(scope="module")
def layout() -> dict:
    return json.loads(LAYOUT.read_text())


def _leaves(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert set(node) >= {"first", "second", "direction"} and node["direction"] in ("row", "column")
    assert 0 < node.get("splitPercentage", 50) < 100
    return _leaves(node["first"]) + _leaves(node["second"])


def test_every_panel_is_laid_out_once_and_known(layout):
    leaves = _leaves(layout["layout"])
    assert sorted(leaves) == sorted(layout["configById"]) and len(set(leaves)) == len(leaves)
    assert {p.split("!")[0] for p in leaves} <= PANEL_TYPES
    assert {"globalVariables", "userNodes", "playbackConfig"} <= set(layout)


def _check_path(path: str, contract, truth_fields: set[str]) -> None:
    m = re.fullmatch(r"(/[\w/]+)\.(\w+)((?:\.@\w+)*)", path)
    assert m, f"{path}: not a topic.field message path"
    topic, field, mods = m.groups()
    assert {x for x in mods.split(".@") if x} <= MODIFIERS, path
    if topic == TOPIC_TRUTH:
        assert field in truth_fields, path
    elif topic == TOPIC_LABELS:
        assert field in LABEL_FIELDS, path
    else:
        assert topic.startswith(TOPIC_DECODED_PREFIX), path
        message = contract.message(topic.removeprefix(TOPIC_DECODED_PREFIX))
        assert field in {s.name for s in message.signals}, path


def test_the_paths_name_what_the_harness_writes(layout):
    contract, truth = load_contract(), set(Plant().truth())
    plots = {k: v for k, v in layout["configById"].items() if k.startswith(("Plot!", "StateTransitions!"))}
    values = [p["value"] for cfg in plots.values() for p in cfg["paths"]]
    for v in values:
        if not re.fullmatch(r"[\d.]+", v):
            _check_path(v, contract, truth)
    # the three the bench watches, as the plant has them and as the ECU sees them on the bus
    assert {"/plant/truth.u_dc", "/plant/truth.i_q", "/plant/truth.delta_f.@rad2deg",
            "/can/decoded/PlantFast.BusVoltage", "/can/decoded/PlantFast.CurrentQ",
            "/can/decoded/PlantSlow.SteerAngle", "/plant/labels.stage_name"} <= set(values)
    (log,) = [v for k, v in layout["configById"].items() if k.startswith("RosOut!")]
    assert log["topicToRender"] == TOPIC_LOG
    assert {v["topicPath"] for k, v in layout["configById"].items() if k.startswith("RawMessages!")} == {
        TOPIC_ECU_STATUS}


def test_the_reference_line_is_the_chopper_threshold(layout):
    (udc,) = [v for v in layout["configById"].values()
              if any(p["value"] == "/plant/truth.u_dc" for p in v.get("paths", []))]
    (ref,) = [p for p in udc["paths"] if re.fullmatch(r"[\d.]+", p["value"])]
    assert float(ref["value"]) == parameter_set("paper").bus.U_br == 13.6
    assert udc["minYValue"] < 13.6 < udc["maxYValue"]  # the line stays in view
