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


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_call(item):
    """A `realtime` test runs untraced: under coverage's tracer the rig, which runs in this
    process, ran late enough to flag its runs spoiled (pyproject.toml)."""
    import coverage

    cov = coverage.Coverage.current() if item.get_closest_marker("realtime") else None
    if cov is None:
        yield
        return
    cov.stop()
    try:
        yield
    finally:
        cov.start()
