"""Every command's help: flags listed bare (no ``<bool>``), arguments by their upper-case names; counts in messages
pluralized."""

from __future__ import annotations

import pytest
import typer

from fodmp_cli.cli import app, main
from fodmp_cli.text import plural


def _command_paths(typer_app: typer.Typer, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    paths = [(*prefix, command.name) for command in typer_app.registered_commands]
    for group in typer_app.registered_groups:
        paths.append((*prefix, group.name))
        paths.extend(_command_paths(group.typer_instance, (*prefix, group.name)))
    return paths


COMMANDS = [(), *_command_paths(app)]


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: " ".join(c) or "fodmp")
def test_help_shows_flags_without_a_value_placeholder(
    command: tuple[str, ...], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([*command, "--help"]) == 0
    text = capsys.readouterr().out
    assert "--help" in text
    assert "<bool>" not in text and "BOOLEAN" not in text


def test_recipe_commands_name_their_argument(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["validate", "--help"]) == 0
    assert "RECIPE" in capsys.readouterr().out
    assert main(["validate"]) == 2
    assert "Missing argument 'RECIPE'" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("count", "noun", "text"), [(1, "episode", "1 episode"), (2, "episode", "2 episodes"), (0, "call", "0 calls")]
)
def test_counts_are_pluralized(count: int, noun: str, text: str) -> None:
    assert plural(count, noun) == text
    assert plural(1, "policy", "policies") == "1 policy" and plural(3, "policy", "policies") == "3 policies"
