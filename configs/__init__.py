"""The configuration files and the DBC shipped with ptdamp; `path(name)` finds them
whether the package runs from a checkout or from an installed venv."""
from pathlib import Path

HERE = Path(__file__).resolve().parent


def path(name: str) -> Path:
    return HERE / name
