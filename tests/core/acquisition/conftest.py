"""Fixtures shared by the acquisition tests."""
from __future__ import annotations

import pytest

from mocap.core.model.anthropometry import default_model


@pytest.fixture(scope="module")
def model():
    return default_model(1.72, 1.05)
