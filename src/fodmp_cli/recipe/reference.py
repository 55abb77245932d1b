"""The recipe field reference (``docs/recipe-reference.md``), generated from the pydantic models.

``python -m fodmp_cli.recipe.reference > docs/recipe-reference.md`` writes it; a test checks that the file in the
repository is what this module generates, so the reference never drifts from the code.
"""

from __future__ import annotations

import json
import types
import typing
from collections.abc import Iterator
from typing import Any

from pydantic import BaseModel
from pydantic_core import PydanticUndefined

from fodmp_cli import registry
from fodmp_cli.recipe.sections import Recipe

HEADER = """# Recipe field reference

Every recipe field with its default and meaning, generated from the pydantic models by
`python -m fodmp_cli.recipe.reference > docs/recipe-reference.md` (a test checks it is current). How recipes compose
(`extends`, `--overlay`, `--set`) and which ones ship: [recipes.md](recipes.md). Paths may contain `{name}`, replaced
by the recipe's name.
"""


def _submodel(annotation: Any) -> type[BaseModel] | None:
    """The section model of a field, also where it is optional (``X | None``)."""
    candidates = typing.get_args(annotation) if isinstance(annotation, types.UnionType) else (annotation,)
    if typing.get_origin(annotation) is typing.Union:
        candidates = typing.get_args(annotation)
    for arg in candidates:
        if isinstance(arg, type) and issubclass(arg, BaseModel):
            return arg
    return None


def _type_name(annotation: Any) -> str:
    if typing.get_origin(annotation) is typing.Literal:
        return " \\| ".join(json.dumps(a) for a in typing.get_args(annotation))
    text = getattr(annotation, "__name__", None) or str(annotation)
    return text.replace("typing.", "").replace("|", "\\|")


def _default(field: Any) -> str:
    if field.is_required():
        return "required"
    value = field.default if field.default is not PydanticUndefined else field.default_factory()
    if isinstance(value, BaseModel):
        return "(section)"
    return f"`{json.dumps(value, default=str)}`"


def _rows(model: type[BaseModel], prefix: str) -> Iterator[str]:
    for name, field in model.model_fields.items():
        dotted = f"{prefix}{name}"
        sub = _submodel(field.annotation)
        description = field.description or ""
        if sub is not None and not description and sub.__doc__ and sub is not BaseModel:
            description = " ".join(sub.__doc__.split())  # a section without a description: its model's docstring
        description = description.replace("|", "\\|")
        if sub is not None and sub.model_fields and name not in ("env", "decoder"):
            optional = " (optional section; unset by default)" if field.default is None else ""
            yield f"| `{dotted}` | section{optional} | | {description} |"
            yield from _rows(sub, f"{dotted}.")
        else:
            yield f"| `{dotted}` | {_type_name(field.annotation)} | {_default(field)} | {description} |"


def _table(model: type[BaseModel], prefix: str) -> list[str]:
    return ["| field | type | default | meaning |", "|---|---|---|---|", *_rows(model, prefix)]


def field_reference() -> str:
    """The reference as markdown: the core sections, then each of fodmp's own env and decoder plugins."""
    lines = [HEADER, "## Core sections", "", *_table(Recipe, "")]
    for kind, section in (("env", "env"), ("decoder", "decoder")):
        for info in registry.available(kind):  # type: ignore[arg-type]
            if info.distribution != "fodmp":  # a third party's plugin documents itself
                continue
            config = registry.load(kind, info.name).Config  # type: ignore[arg-type]
            lines += ["", f"## `{section}: {{name: {info.name}}}`", ""]
            lines += [*(config.__doc__ or "").strip().splitlines()[:1], ""]
            lines += _table(config, f"{section}.") if config.model_fields else ["(no fields of its own)"]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":  # pragma: no cover
    print(field_reference(), end="")
