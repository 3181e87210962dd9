"""The tables of docs/results.md (and the few the README keeps) that a command makes are written
there by that command: each
sits between two marker lines, and rerunning the command replaces what is between them, so a
number is refreshed where it is read instead of being retyped (issue 28).

    <!-- begin NAME -->
    | ... the table ... |

    made by `COMMAND` at COMMIT on MACHINE
    <!-- end NAME -->

A document without the block is refused with the marker lines to add: a command never writes
a table where no one placed one.
"""
from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path

BEGIN, END = "<!-- begin {} -->", "<!-- end {} -->"
ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "results.md"  # in a checkout; an installed package names its own
README = ROOT / "README.md"  # the front door keeps a few of the same tables


class NoBlock(ValueError):
    pass


def machine() -> str:
    """The CPU model and the cores this process may use: what a figure of speed depends on."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    n = len(os.sched_getaffinity(0))
    return f"{model}, {n} core{'s' * (n != 1)}"


def commit() -> str:
    """The checkout's commit (with -dirty for uncommitted changes), or "no checkout"."""
    try:
        return subprocess.run(["git", "-C", str(ROOT), "describe", "--always", "--dirty"], check=True,
                              capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "no checkout"


def check(name: str, doc: Path = DOC) -> tuple[int, int]:
    """Where the block `name` of `doc` begins and ends; NoBlock if it has none. A long command
    asks before it starts, so a run is not lost to a misspelt name at its end."""
    begin, end = BEGIN.format(name), END.format(name)
    try:
        text = doc.read_text()
    except OSError as e:
        raise NoBlock(f"{doc}: {e.strerror}") from None
    i, j = text.find(begin), text.find(end)
    if i < 0 or j < i:
        raise NoBlock(f"{doc}: no block {name!r}; add the lines {begin!r} and {end!r} where it goes")
    return i + len(begin), j


def provenance(command: str) -> str:
    return f"made by `{command}` at `{commit()}` on {machine()}"


def refresh(name: str, body: str, command: str, doc: Path = DOC, made: str | None = None) -> Path:
    """Put `body` in the block `name` of `doc`, with the command that made it, the commit and
    the machine under it (`made`, where a caller writing several documents took it once)."""
    i, j = check(name, doc)
    text = doc.read_text()
    made = made or provenance(command)
    doc.write_text(f"{text[:i]}\n{body.strip()}\n\n{made}\n{text[j:]}")
    return doc


def refresh_all(name: str, body: str, command: str, docs: tuple[Path, ...] = (DOC, README)) -> list[Path]:
    """refresh() in each of `docs` that has the block `name`; NoBlock if none has it. The commit
    is taken before the first is written, which would make the others' checkout dirty."""
    written, made = [], provenance(command)
    for doc in docs:
        try:
            written.append(refresh(name, body, command, doc, made))
        except NoBlock:
            continue
    if not written:
        raise NoBlock(f"no block {name!r} in {', '.join(map(str, docs))}; add the lines "
                      f"{BEGIN.format(name)!r} and {END.format(name)!r} where it goes")
    return written
