"""The ``fodmp`` command line: parse, load the recipe, call a stage function, print the result.

stdout carries data (one JSON document with ``--json``); stderr carries logs and progress.
Exit codes: 0 success, 1 failure at run time, 2 bad input (usage, recipe, file).
"""

from __future__ import annotations

import signal
from typing import Annotated, Any

import typer
from typer.core import TyperCommand, TyperGroup

from fodmp_cli import __version__, registry
from fodmp_cli.commands import register_all
from fodmp_cli.commands.options import JsonFlag, OverlayFlag, RecipeArg, SetFlag
from fodmp_cli.commands.output import emit
from fodmp_cli.errors import StageError, UserError
from fodmp_cli.interrupts import Interrupted
from fodmp_cli.process_exit import exit_process


def _interrupt_exit_code(exc: KeyboardInterrupt) -> int:
    """Say what was interrupted (Ctrl-C, or SIGTERM where a stage turned it into an interrupt) and return the
    shell's exit code for the signal."""
    typer.echo(f"interrupted: {exc}" if str(exc) else "interrupted", err=True)
    return exc.exit_code if isinstance(exc, Interrupted) else 128 + signal.SIGINT


class _FlagsWithoutValue:
    """Help lists a flag (``--json``, ``--resume``, ``--help``) bare, without the ``<bool>`` of a value it takes
    none of."""

    def get_params(self, ctx: Any) -> list[Any]:
        params = super().get_params(ctx)  # type: ignore[misc]
        for param in params:
            if getattr(param, "is_flag", False) and param.metavar is None:
                param.metavar = ""
        return params


class FodmpCommand(_FlagsWithoutValue, TyperCommand):
    """Every fodmp command."""


class FodmpGroup(_FlagsWithoutValue, TyperGroup):
    """``fodmp`` and its command groups. An interrupt inside a command is reported here: typer would turn it into
    a bare exit code before :func:`main` could say what stopped where."""

    def invoke(self, ctx: Any) -> Any:
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt as exc:
            raise typer.Exit(_interrupt_exit_code(exc)) from None


def _use_fodmp_classes(typer_app: typer.Typer) -> None:
    """Build every registered command and group with :class:`FodmpCommand` and :class:`FodmpGroup`."""
    for command in typer_app.registered_commands:
        if command.cls in (None, TyperCommand):  # typer's default (newer releases name it, older leave None)
            command.cls = FodmpCommand
    for group in typer_app.registered_groups:
        group.cls = FodmpGroup
        if group.typer_instance is not None:
            _use_fodmp_classes(group.typer_instance)


app = typer.Typer(
    name="fodmp",
    cls=FodmpGroup,
    help="FODMP: fast one-step diffusion of movement primitives. Pipeline stages configured by YAML recipes.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version_callback(value: bool) -> None:
    if value:
        typer.echo(f"fodmp {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version_callback, is_eager=True, help="print the version")
    ] = False,
) -> None:
    """fodmp command line."""


@app.command("plugins")
def plugins_command(as_json: JsonFlag = False) -> None:
    """List every decoder and env plugin with the module and distribution that provides it."""
    infos = [*registry.available("decoder"), *registry.available("env")]
    if as_json:
        emit(
            {
                "decoders": [i.as_dict() for i in infos if i.kind == "decoder"],
                "envs": [i.as_dict() for i in infos if i.kind == "env"],
            },
            True,
        )
        return
    lines = []
    for kind in ("decoder", "env"):
        lines.append(f"{kind}s:")
        rows = [i for i in infos if i.kind == kind]
        lines.extend(f"  {i.name:<12} {i.target:<40} ({i.distribution} {i.version})" for i in rows)
        if not rows:
            lines.append("  (none installed)")
    emit(None, False, "\n".join(lines))


@app.command("validate")
def validate_command(
    recipe: RecipeArg, overrides: SetFlag = None, overlays: OverlayFlag = None, as_json: JsonFlag = False
) -> None:
    """Load a recipe, merge --overlay files, apply --set overrides and print the fully resolved recipe."""
    # Imported when the command runs: recipes validate plugin configs, which import an env plugin (a simulator).
    from fodmp_cli.recipe import load_recipe

    resolved = load_recipe(recipe, overrides or [], overlays or []).resolved()
    emit(resolved, as_json)


register_all(app)
_use_fodmp_classes(app)


def main(argv: list[str] | None = None) -> int:
    """Console entry point: run the typer app, turning known errors into messages and exit codes."""
    try:
        result = app(args=argv, standalone_mode=False)
    except (UserError, registry.PluginError) as exc:
        typer.echo(f"error: {exc}", err=True)
        return 2
    except StageError as exc:
        typer.echo(f"error: {exc}", err=True)
        return 1
    except KeyboardInterrupt as exc:  # outside a command (FodmpGroup reports those inside one)
        return _interrupt_exit_code(exc)
    except Exception as exc:
        # Usage errors (typer >= 0.2x vendors click; older releases depend on it).
        try:
            from click.exceptions import ClickException, UsageError
        except ModuleNotFoundError:
            from typer._click.exceptions import ClickException, UsageError
        if isinstance(exc, typer.Exit):
            return exc.exit_code
        if isinstance(exc, ClickException):
            exc.show()
            return 2 if isinstance(exc, UsageError) else exc.exit_code
        if isinstance(exc, typer.Abort):
            typer.echo("aborted", err=True)
            return 1
        raise
    # Outside standalone mode typer returns an exit code (FodmpGroup's after an interrupt) instead of raising it.
    return result if isinstance(result, int) else 0


def console() -> None:
    """The ``fodmp`` command: :func:`main`, then the process ends with its exit code (see ``process_exit``)."""

    exit_process(main())


if __name__ == "__main__":  # pragma: no cover
    console()
