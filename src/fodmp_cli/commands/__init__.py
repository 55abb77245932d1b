"""Stage commands, one module each; every module listed here exposes ``register(app)``.

Keeping stages in their own modules keeps ``cli.py`` thin and lets each stage own its flags.
"""

from __future__ import annotations

from importlib import import_module

import typer

#: modules under fodmp_cli.commands, in the order their commands appear in ``fodmp --help``
COMMAND_MODULES: list[str] = [
    "collect",
    "dataset",
    "teacher",
    "distill",
    "evaluate",
    "run",
    "report",
    "export",
    "serve",
    "robot",
]


def register_all(app: typer.Typer) -> None:
    for name in COMMAND_MODULES:
        import_module(f"fodmp_cli.commands.{name}").register(app)
