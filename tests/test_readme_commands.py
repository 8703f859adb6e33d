"""Every ``python -m pico_lab`` command of the README's code blocks, and the overrides its prose shows, composes.

A README command that no longer composes (a renamed group, option or key) fails here before a newcomer types it. The
commands that finish in seconds also run end to end elsewhere: ``--help`` (tests/test_first_hour.py), ``task=list``,
``+experiment=smoke`` and its multirun (tests/test_cli.py); the grids' every job config composes in
tests/test_configs.py.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
from hydra.core.global_hydra import GlobalHydra

from pico_lab.configs import compose_config

README = Path(__file__).resolve().parent.parent / "README.md"
#: Overrides the README's prose shows in backticks (``a|b`` lists the options), composed alone.
PROSE = re.compile(r"`((?:data|trainer|task)=[^`…]*)`")


def _code_commands(text: str) -> list[str]:
    commands, in_block = [], False
    for line in text.splitlines():
        if line.startswith("```"):
            in_block = not in_block
            continue
        if in_block:
            for part in line.split("&&"):
                part = re.split(r"\s+#", part)[0].strip()
                if part.startswith("python -m pico_lab"):
                    commands.append(part)
    return commands


def _overrides(command: str) -> list[str] | None:
    """The overrides one run of ``command`` composes: a multirun's first value of each list; None for ``--help``."""
    args = shlex.split(command)[3:]
    if "--help" in args:
        return None
    return [a.split(",")[0] if "=" in a and not a.startswith("'") else a for a in args if a != "-m"]


def _prose_overrides(text: str) -> list[list[str]]:
    found = []
    for match in PROSE.finditer(text):
        words = match.group(1).split()
        first, _, options = words[0].partition("=")
        for option in options.split("|"):
            found.append([f"{first}={option}", *words[1:]])
    return found


COMMANDS = _code_commands(README.read_text())
PROSE_OVERRIDES = _prose_overrides(README.read_text())


def test_the_readme_shows_the_commands_this_test_reads():
    assert len(COMMANDS) >= 10 and any("+experiment=light_shift" in c for c in COMMANDS), COMMANDS
    assert ["data=m2ad", "data.root=/path/M2AD_256"] in PROSE_OVERRIDES and ["trainer=ddp"] in PROSE_OVERRIDES


@pytest.mark.parametrize("command", COMMANDS)
def test_every_readme_command_composes(command):
    overrides = _overrides(command)
    if overrides is None:
        return  # the project's --help runs in tests/test_first_hour.py
    try:
        assert compose_config(overrides).task, command
    finally:
        GlobalHydra.instance().clear()


@pytest.mark.parametrize("overrides", PROSE_OVERRIDES, ids=" ".join)
def test_every_override_the_readme_prose_shows_composes(overrides):
    try:
        compose_config(overrides)
    finally:
        GlobalHydra.instance().clear()
