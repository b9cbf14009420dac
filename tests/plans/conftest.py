"""Fixtures of the plan tests (tests/conftest.py holds those of every folder)."""

from __future__ import annotations

import pytest

from hil.plans import vocabulary


@pytest.fixture(scope="module")
def vocab():
    """The plan vocabulary (signals, metrics, messages, controllers) plans are checked against."""
    return vocabulary()
