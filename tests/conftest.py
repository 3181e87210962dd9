"""Shared fixtures: the nominal plant and the default configuration."""
import pytest

from ptdamp.service.config import Config
from ptdamp.service.control.model import PlantParams
from tests.untraced import untraced


@pytest.fixture(scope="session")
def plant() -> PlantParams:
    return PlantParams()


@pytest.fixture(scope="session")
def cfg() -> Config:
    return Config()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_call(item):
    """A `realtime` test runs untraced: under coverage's tracer the rig, which runs in this
    process, ran late enough to flag its runs spoiled. A `study` test too: its many closed-loop
    runs spend their time in lines the unit tests cover, and traced they took 2-3 times as long
    (pyproject.toml)."""
    if item.get_closest_marker("realtime") or item.get_closest_marker("study"):
        with untraced():
            yield
    else:
        yield
