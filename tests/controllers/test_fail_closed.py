"""Fail closed in the controllers: a non-finite or huge override is refused by name, and gains
that overflow are a ControllerError, not a traceback."""

from __future__ import annotations

import math

import pytest

from hil.controllers import make_controller
from hil.controllers.registry import MAX_MAGNITUDE
from hil.errors import ControllerError, HilError


@pytest.mark.parametrize("name,key", [("ladrc", "omega_c"), ("ladrc", "omega_o"), ("pi", "omega_c"), ("pid", "P_max"),
                                      ("dissipation", "U_warn")])
@pytest.mark.parametrize("value", [math.inf, -math.inf, math.nan, 10 * MAX_MAGNITUDE])
def test_non_finite_or_huge_overrides_are_refused(name, key, value):
    with pytest.raises(ControllerError, match=key):
        make_controller(name, **{key: value})


def test_controller_errors_belong_to_the_tree_and_are_value_errors():
    with pytest.raises(HilError) as e:
        make_controller("ladrc", omega_c=math.inf)
    assert isinstance(e.value, ValueError) and e.value.exit_status == 2
