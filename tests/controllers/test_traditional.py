"""The `traditional` reference controller (the paper's traditional dissipation): it steers as
`dissipation` does and requests the chopper so that the resistor burns what the machine returns;
the retained energy is then about 0 J (docs/controllers.md)."""

from __future__ import annotations

import pytest

from hil.controllers import CONTROLLERS, make_controller
from hil.controllers.base import MODE_VOLTAGE, Command, Measurement
from hil.controllers.traditional import TraditionalController
from hil.driver import Manoeuvre, run_closed_loop
from hil.errors import ControllerError

# the return of Fig. 5 at 30 km/h: 9 deg out in 0.5 s, held, back in 0.4 s (a regenerating return)
RETURN = Manoeuvre(v_kmh=30.0, delta_deg=9.0, t_start=0.05, t_steer=0.5, t_hold=0.3, t_return=0.4, t_after=0.5)


def test_it_is_registered_and_checks_its_parameter():
    assert "traditional" in CONTROLLERS
    c = make_controller("traditional")
    assert isinstance(c, TraditionalController) and c.name == "traditional"
    with pytest.raises(ControllerError, match="burn_share"):
        make_controller("traditional", burn_share=1.5)


def _meas(k: int, i_q: float) -> Measurement:
    return Measurement(k * 1e-3, 12.0, i_q, 0.0, 0.0, 0.0, 0.0, 1.0)


def test_the_requests_burn_the_returned_energy_within_half_a_period():
    """-1.5 u_q i_q = 6 W returned for 1 s at 12 V: the chopper (14.4 W when closed) is requested
    in 6 / 14.4 of the periods, and the burnt energy stays within half a closed period's burn
    (7.2 mJ) of the returned energy at every period."""
    c = make_controller("traditional")
    returned = burnt = 0.0
    for k in range(1000):
        on = c.chopper(Command(MODE_VOLTAGE, 0.0, 1.0), _meas(k, -4.0))
        returned += 6.0e-3
        burnt += 12.0**2 / 10.0 * 1e-3 if on else 0.0
        assert abs(burnt - returned) <= 0.5 * 14.4e-3 + 1e-12
    assert c.requests == pytest.approx(1000 * 6.0 / 14.4, abs=1)


def test_no_request_while_motoring():
    c = make_controller("traditional")
    assert not any(c.chopper(Command(MODE_VOLTAGE, 0.0, 1.0), _meas(k, 4.0)) for k in range(500))
    assert not any(c.chopper(Command(0), _meas(k, -4.0)) for k in range(500))  # gates off: nothing booked


def test_a_return_retains_about_nothing_where_dissipation_keeps_it():
    """The same return on the CAN loop: the same steering, so the same gross recovery as the
    dissipation baseline; its E_R takes it all (net within 2 % of gross), the baseline keeps
    nearly all (its chopper, above U_br only, takes 2 % here)."""
    trad = run_closed_loop(RETURN, "traditional", record=False)
    diss = run_closed_loop(RETURN, "dissipation", record=False)
    g = diss.ledger.E_rec_gross
    assert g > 1.0 and trad.ledger.E_rec_gross == pytest.approx(g, rel=0.02)
    assert diss.ledger.E_rec_net > 0.9 * g
    assert trad.ledger.E_R > 0.9 * g and abs(trad.ledger.E_rec_net) < 0.02 * g
    assert abs(trad.ledger.residual) < 1e-3 * trad.ledger.E_SAT_ava
