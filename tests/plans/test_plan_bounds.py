"""The loader's input bounds (hil.plans._document, hil.plans._plan): the document's size, its
nesting, its aliases, the size of its values, odd YAML scalars. Each is a one-line PlanError,
never a traceback (docs/test_plans.md, "Input bounds")."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.plans import PlanError, load_plan


def _error(tmp_path: Path, vocab, text: str | bytes) -> PlanError:
    p = tmp_path / "plan.yaml"
    p.write_bytes(text.encode() if isinstance(text, str) else text)
    with pytest.raises(PlanError) as ei:
        load_plan(p, vocab)
    msg = str(ei.value)
    assert "\n" not in msg and msg.startswith(f"{p}:{ei.value.line}: key {ei.value.key!r}: expected "), msg
    assert len(msg) < 600, msg  # what was found is shown cut short
    return ei.value


def test_document_larger_than_1_mib(tmp_path, vocab):
    e = _error(tmp_path, vocab, "duration: 1 s\n" + "# padding\n" * 110_000)
    assert e.key == "(file)" and "at most 1 MiB" in e.expected


@pytest.mark.parametrize("opening, closing", [("[", "]"), ("{a: ", "}")])
def test_deep_nesting(tmp_path, vocab, opening, closing):
    e = _error(tmp_path, vocab, "duration: 1 s\ndescription: " + opening * 400 + "x" + closing * 400 + "\n")
    assert e.key == "(document)" and e.line == 2 and "nested at most 64 levels" in e.expected


def test_deep_nesting_through_aliases(tmp_path, vocab):
    # each anchor nests 40 levels and holds the one before: 80 levels once expanded
    inner = "[" * 40 + "x" + "]" * 40
    outer = "[" * 40 + "*a" + "]" * 40
    e = _error(tmp_path, vocab, f"duration: 1 s\nbus: {{channel: &a {inner}}}\ndescription: {outer}\n")
    assert e.key == "(document)" and e.line == 3 and "nested at most 64 levels" in e.expected


def _maze(levels: int) -> str:
    """Each list holds the one before twice: 2**levels holds once the aliases are expanded."""
    lines = ["scenario:", "  steering:", "    - repeat: 1", "      segments: &l0 [{hold: 1 ms}, {hold: 1 ms}]"]
    for i in range(1, levels):
        lines += ["    - repeat: 1",
                  f"      segments: &l{i} [{{repeat: 1, segments: *l{i - 1}}}, {{repeat: 1, segments: *l{i - 1}}}]"]
    return "\n".join(lines) + "\n"


def test_alias_maze_is_refused_before_it_is_walked(tmp_path, vocab):
    text = _maze(24)
    assert len(text) < 3000
    e = _error(tmp_path, vocab, text)
    assert e.key == "(document)" and "aliases expanded" in e.expected, str(e)


def test_alias_maze_in_plant_overrides(tmp_path, vocab):
    lines = ["duration: 1 s", "plant:", "  overrides:", "    m0: &m0 {a: 1, b: 1}"]
    lines += [f"    m{i}: &m{i} {{a: *m{i - 1}, b: *m{i - 1}}}" for i in range(1, 24)]
    e = _error(tmp_path, vocab, "\n".join(lines) + "\n")
    assert e.key == "(document)" and "aliases expanded" in e.expected, str(e)


def test_alias_inside_its_own_anchor(tmp_path, vocab):
    e = _error(tmp_path, vocab, "scenario:\n  steering: &a\n    - {repeat: 1, segments: *a}\n")
    assert e.key == "(document)" and e.line == 3 and "alias" in e.expected, str(e)


def test_a_plain_alias_still_loads(tmp_path, vocab):
    p = tmp_path / "plan.yaml"
    p.write_text("scenario:\n  steering:\n    - &h {hold: 1 s}\n    - {ramp_to: 2 deg, over: 1 s}\n    - *h\n")
    assert load_plan(p, vocab).duration == 3.0


def test_long_values(tmp_path, vocab):
    e = _error(tmp_path, vocab, "duration: 1 s\ndescription: " + "x" * 5000 + "\n")
    assert e.key == "(document)" and e.line == 2 and "at most 4096 characters" in e.expected
    e = _error(tmp_path, vocab, "duration: 1 s\nname: " + "n" * 65 + "\n")
    assert e.key == "name" and "at most 64" in e.expected
    e = _error(tmp_path, vocab, "duration: 1 s\ncontrollers: [{name: pi, label: " + "l" * 65 + "}]\n")
    assert e.key == "controllers[0].label" and "at most 64" in e.expected
    e = _error(tmp_path, vocab, "duration: 2 s\nfaults:\n  - {at: 1 s, kind: source_loss, name: " + "f" * 65 + "}\n")
    assert e.key == "faults[0].name" and "at most 64" in e.expected
    e = _error(tmp_path, vocab, "duration: 2 s\nassertions:\n  - {metric: E_R, below: 1 J, name: " + "a" * 257 + "}\n")
    assert e.key == "assertions[0].name" and "at most 256" in e.expected


@pytest.mark.parametrize("text, key", [
    ("duration: 1 s\nseed: " + "9" * 4000 + "\n", "seed"),  # a number of thousands of digits
    ("duration: 1 s\nseed: " + "9" * 5000 + "\n", "(document)"),
    ("duration: " + "9" * 400 + "\n", "duration"),  # an integer no float holds
    ("duration: 1 s\nscenario: {speed: [{at: 0 s, set: " + "9" * 400 + " km/h}]}\n", "scenario.speed[0].set"),
    ("duration: 1 s\nplant: {overrides: {pmsm.P_n: " + "9" * 400 + "}}\n", "plant.overrides.pmsm.P_n"),
    ("duration: 1 s\ncontrollers: [{name: pi, overrides: {k_p: " + "9" * 400 + "}}]\n", "controllers[0].overrides.k_p"),
    ("duration: 1 s\nscenario: {steering: [{repeat: " + "9" * 400 + ", segments: [{hold: 1 s}]}]}\n",
     "scenario.steering[0].repeat"),
])
def test_huge_integers(tmp_path, vocab, text, key):
    assert _error(tmp_path, vocab, text).key == key


@pytest.mark.parametrize("value", [
    "2001-13-45",  # a timestamp yaml cannot build (ValueError)
    "!!int abc", "!!float abc", "!!bool maybe", "!!timestamp x", "!!binary '%'", "!!python/object:os.system x",
    "!!null x", "!!str", "!!set {a}", "!!omap [a]",
])
def test_odd_scalars(tmp_path, vocab, value):
    e = _error(tmp_path, vocab, f"duration: 1 s\nseed: {value}\n")
    assert e.key == "seed" and e.line == 2


def test_non_utf8_and_control_characters(tmp_path, vocab):
    assert _error(tmp_path, vocab, b"duration: 1 s\nname: \xff\n").key == "(file)"
    assert _error(tmp_path, vocab, "duration: 1 s\nname: a\x07b\n").key == "(document)"


def test_segments_after_repeats(tmp_path, vocab):
    e = _error(tmp_path, vocab, "scenario:\n  steering:\n    - {repeat: 100001, segments: [{hold: 1 ms}]}\n")
    assert e.key == "scenario.steering[0].repeat" and "1..100000" in e.expected
    two = "    - {repeat: 60000, segments: [{hold: 1 ms}]}\n"
    e = _error(tmp_path, vocab, "scenario:\n  steering:\n" + two + two)
    assert e.key == "scenario.steering" and e.line == 3 and "at most 100000 segments" in e.expected
