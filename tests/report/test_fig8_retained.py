"""Fig. 8 shows the retained (net) recovered power, the slope of the ledger's E_rec_net: a
recovery strategy's pulses, and a traditional drive that burns what it recovers at about 0 W
(docs/paper-comparison.md). Synthetic logs of tests/report/test_report.py."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from hil.report import _figures as F
from hil.report._report import Trace, _names, read_run
from tests.report.test_report import write_run


def _ledger(t: np.ndarray, net: np.ndarray, raw_limit: int) -> Trace:
    tr = Trace(("E_rec_gross", "E_rec_net"), 100, raw_limit)
    tr.add(np.round(t * 1e9).astype(np.int64), np.column_stack((np.maximum(net, 0.0), net)))
    return tr


@pytest.mark.parametrize("raw_limit", [10**6, 500])
def test_retained_power_is_the_slope_of_E_rec_net(raw_limit):
    """2 J/s of net energy is 2 W, kept sample by sample (exactly) or folded into envelope
    columns (power-of-two ns wide: 26 or 27 of the 10 ms records a column, so a column's
    midpoint is up to half a record, ~2 %, off its centre)."""
    t = np.arange(1, 5001) * 0.01
    tr = _ledger(t, 2.0 * t, raw_limit)
    assert tr.binned == (raw_limit < 5000)
    tp, p = F.retained_power(tr)
    assert len(tp) > 50 and np.allclose(p, 2.0, rtol=0.025 if tr.binned else 1e-6)
    assert tp[0] > 0 and np.all(np.diff(tp) > 0)


def test_fig8_draws_retained_power_and_a_burning_drive_at_about_0_W(tmp_path):
    """A recovery run retains its pulses (up to 0.7 * 25 W); a traditional-like run with the same
    gross pulses whose net stays at 0 J (everything burnt) draws its retained power at 0 W and
    says E_rec_net = 0 J."""
    rec = read_run(write_run(tmp_path / "ladrc.mcap", "ladrc", duration=13.0, frames=False).path)
    burnt = read_run(write_run(tmp_path / "traditional.mcap", "traditional", duration=13.0, frames=False, p_r=17.5).path)
    # the ledgers as the plant books them: the recovery run keeps the integral of its P_rec, the
    # traditional-like one nothing
    t = np.arange(1, 13001) * 1e-3
    phase = np.fmod(t, 6.0)
    ret = (phase >= 2.2) & (phase < 2.8)
    p_rec = np.where(ret, 0.7 * 25.0 * (1.0 - (phase - 2.2) / 0.6), 0.0)  # write_run's P_rec
    rec = replace(rec, ledger=_ledger(t, np.cumsum(p_rec) * 1e-3, 10**6))
    burnt = replace(burnt, ledger=_ledger(t, np.zeros_like(t), 10**6),
                    ledger_final={**burnt.ledger_final, "E_rec_net": 0.0})
    runs = [rec, burnt]
    plot = F._fig8_power(runs, _names(runs))
    assert plot.title.startswith("Fig. 8: retained (net) recovered power")
    axes = plot.figure.axes
    retained = [[ln for ln in ax.get_lines() if ln.get_gid() == F.RETAINED][0] for ax in axes[:2]]
    p_rec, p_burnt = (np.asarray(ln.get_ydata()) for ln in retained)
    assert p_rec.max() == pytest.approx(0.7 * 25.0, rel=0.1) and p_rec.min() > -1e-9
    assert np.abs(p_burnt).max() == 0.0
    notes = [x.get_text() for x in axes[1].texts if x.get_gid() == F.RETAINED]
    assert notes == ["retained E_rec_net = 0 J (mean 0 W)"]
