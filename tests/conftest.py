"""Shared fixtures: the nominal plant and the default configuration."""
import pytest

from ptdamp.service.config import Config
from ptdamp.service.control.model import PlantParams


@pytest.fixture(scope="session")
def plant() -> PlantParams:
    return PlantParams()


@pytest.fixture(scope="session")
def cfg() -> Config:
    return Config()
