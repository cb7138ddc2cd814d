"""Tests of the driver's parameter checks."""

from __future__ import annotations

import pytest
from visnav_driver.errors import DriverParameterError
from visnav_driver.settings import PARAMETERS, check_parameter, settings_from_values


def test_defaults_are_valid() -> None:
    settings = settings_from_values({})
    assert settings.wait_for_subscribers == 0
    assert all(check_parameter(name, doc.default) is None for name, doc in PARAMETERS.items())


@pytest.mark.parametrize("value", [-1, 1001, 1.5, True, "2"])
def test_wait_for_subscribers_must_be_a_small_count(value: object) -> None:
    reason = check_parameter("wait_for_subscribers", value)
    assert reason is not None and "wait_for_subscribers must be an integer" in reason
    with pytest.raises(DriverParameterError, match="wait_for_subscribers"):
        settings_from_values({"wait_for_subscribers": value})


def test_wait_for_subscribers_accepts_a_count() -> None:
    assert settings_from_values({"wait_for_subscribers": 2}).wait_for_subscribers == 2
