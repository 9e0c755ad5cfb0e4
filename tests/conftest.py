import warnings

import pytest

from servocon.exceptions import ServoconWarning


@pytest.fixture(autouse=True)
def _quiet_physics_warnings():
    """Physics warnings are asserted where they matter; elsewhere they are noise."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ServoconWarning)
        yield
