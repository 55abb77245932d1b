"""Loading recipes: YAML files, their extends chains, --set overrides, and readable validation errors."""

from __future__ import annotations

import copy
import difflib
import json
import stat
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ValidationError

from fodmp_cli import registry
from fodmp_cli.api import PluginConfig
from fodmp_cli.errors import UserError
from fodmp_cli.recipe.sections import PluginSection, Recipe


class RecipeError(UserError):
    """A recipe cannot be loaded; ``str()`` is a complete, user-facing message (one problem per line)."""

    def __init__(self, source: str, problems: Sequence[str]) -> None:
        self.source = source
        self.problems = list(problems)
        super().__init__("\n".join(f"{source}: {p}" for p in self.problems))


def deep_merge(base: Mapping[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    """Mappings merge key by key; anything else in ``top`` replaces ``base``'s value."""
    out = copy.deepcopy(dict(base))
    for key, value in top.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


#: a recipe file larger than this is refused before it is read (the shipped ones are under 5 kB)
MAX_RECIPE_BYTES = 1 << 20
#: deepest nesting of mappings and lists (a recipe's is 4); the YAML composer recurses per level
MAX_YAML_DEPTH = 64
#: most values a recipe may hold once every alias is expanded: a few hundred bytes of aliases can stand for billions
MAX_YAML_VALUES = 100_000


class _YamlBoundsError(Exception):
    """A YAML text past one of the bounds above; the message says which, and where."""


class _BoundedLoader(yaml.SafeLoader):
    """PyYAML's safe loader, refusing nesting deeper than MAX_YAML_DEPTH and an alias inside its own anchor."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._open_anchors: list[str | None] = []

    def compose_node(self, parent: yaml.Node | None, index: Any) -> yaml.Node:
        event = self.peek_event()
        where = f"line {event.start_mark.line + 1}, column {event.start_mark.column + 1}"
        if isinstance(event, yaml.AliasEvent):
            if event.anchor in self._open_anchors:
                raise _YamlBoundsError(f"{where}: alias *{event.anchor} refers to a node that contains it")
            return super().compose_node(parent, index)
        if len(self._open_anchors) >= MAX_YAML_DEPTH:
            raise _YamlBoundsError(f"{where}: nested deeper than {MAX_YAML_DEPTH} levels")
        self._open_anchors.append(getattr(event, "anchor", None))
        try:
            return super().compose_node(parent, index)
        finally:
            self._open_anchors.pop()


def _expanded_values(root: yaml.Node) -> int:
    """How many values ``root`` holds with every alias expanded (an aliased node counts each time it is used),
    computed once per distinct node; stops counting past MAX_YAML_VALUES."""
    sizes: dict[int, int] = {}

    def size(node: yaml.Node) -> int:
        if id(node) not in sizes:
            if isinstance(node, yaml.SequenceNode):
                children = list(node.value)
            elif isinstance(node, yaml.MappingNode):
                children = [child for pair in node.value for child in pair]
            else:
                children = []
            sizes[id(node)] = min(1 + sum(size(child) for child in children), MAX_YAML_VALUES + 1)
        return sizes[id(node)]

    return size(root)


def load_yaml_text(text: str, source: str) -> Any:
    """Parse one YAML document within the bounds above; RecipeError naming ``source`` for anything else."""
    loader = _BoundedLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        if _expanded_values(node) > MAX_YAML_VALUES:
            raise _YamlBoundsError(f"aliases expand it to more than {MAX_YAML_VALUES} values")
        return loader.construct_document(node)
    except _YamlBoundsError as exc:
        raise RecipeError(source, [f"refused: {exc}"]) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise RecipeError(source, [f"invalid YAML: {where}{problem}"]) from None
    finally:
        loader.dispose()


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        info = path.stat()
    except FileNotFoundError:
        raise RecipeError(str(path), ["file not found"]) from None
    except OSError as exc:
        raise RecipeError(str(path), [f"cannot read it ({exc.strerror or exc})"]) from None
    if stat.S_ISDIR(info.st_mode):
        raise RecipeError(str(path), ["is a directory, expected a YAML recipe file"])
    if not stat.S_ISREG(info.st_mode):  # a FIFO or a device would block or never end
        raise RecipeError(str(path), ["is not a regular file (a pipe or a device?), expected a YAML recipe file"])
    if info.st_size > MAX_RECIPE_BYTES:
        raise RecipeError(str(path), [f"is {info.st_size} bytes; a recipe file is at most {MAX_RECIPE_BYTES} bytes"])
    try:
        text = path.read_bytes()[: MAX_RECIPE_BYTES + 1].decode("utf-8")
    except UnicodeDecodeError:
        raise RecipeError(str(path), ["is not UTF-8 text"]) from None
    except OSError as exc:
        raise RecipeError(str(path), [f"cannot read it ({exc.strerror or exc})"]) from None
    data = load_yaml_text(text, str(path))
    if data is None:
        raise RecipeError(str(path), ["is empty; expected a mapping with at least 'name' and 'env'"])
    if not isinstance(data, dict):
        raise RecipeError(str(path), [f"expected a mapping at the top level, found {type(data).__name__}"])
    return data


def load_raw(path: str | Path, _chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """Read a recipe file and the files it ``extends``, deep-merged, without validating.

    ``extends`` names one file or a list of them (paths relative to the extending file): they are merged in order,
    each on top of the ones before, and the extending file on top of them all.
    """
    path = Path(path)
    resolved = path.resolve()
    if resolved in _chain:
        cycle = " -> ".join(str(p) for p in (*_chain, resolved))
        raise RecipeError(str(path), [f"'extends' forms a cycle: {cycle}"])
    data = _read_yaml(path)
    parents = data.pop("extends", None)
    if parents is None:
        return data
    if isinstance(parents, str):
        parents = [parents]
    if not isinstance(parents, list) or not all(isinstance(p, str) for p in parents):
        found = type(parents).__name__ if not isinstance(parents, list) else "a list with non-path entries"
        raise RecipeError(str(path), [f"extends: expected a file path or a list of them, found {found}"])
    merged: dict[str, Any] = {}
    for parent in parents:
        parent_path = Path(parent) if Path(parent).is_absolute() else path.parent / parent
        if not parent_path.exists():
            raise RecipeError(str(path), [f"extends: file not found: {parent_path}"])
        merged = deep_merge(merged, load_raw(parent_path, (*_chain, resolved)))
    return deep_merge(merged, data)


def load_layers(path: str | Path, overlays: Sequence[str | Path] = ()) -> dict[str, Any]:
    """A recipe file with ``overlays`` merged on top in order (``--overlay``: as if its ``extends`` list ended with
    them, with the recipe's own values under theirs), without validating."""
    data = load_raw(path)
    for overlay in overlays:
        data = deep_merge(data, load_raw(overlay))
    return data


def parse_override(text: str) -> tuple[list[str], Any]:
    """``"teacher.steps=200"`` -> (["teacher", "steps"], 200); the value is read as YAML."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise RecipeError("--set", [f"expected KEY.PATH=VALUE, got {text!r}"])
    try:
        parsed = load_yaml_text(value, f"--set {key}") if value.strip() else ""
    except RecipeError as exc:
        if not exc.problems[0].startswith("invalid YAML"):
            raise
        parsed = value  # not valid YAML: take the text literally
    return key.split("."), parsed


def apply_overrides(data: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    out = copy.deepcopy(data)
    for text in overrides:
        keys, value = parse_override(text)
        node = out
        for depth, key in enumerate(keys[:-1]):
            child = node.get(key)
            if child is None:
                child = node[key] = {}
            elif not isinstance(child, dict):
                where = ".".join(keys[: depth + 1])
                raise RecipeError("--set", [f"{text!r}: {where} is a {type(child).__name__}, not a section"])
            node = child
        node[keys[-1]] = value
    return out


def _describe(value: Any) -> str:
    text = json.dumps(value, default=str) if not isinstance(value, str) else repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _fields_at(model: type[BaseModel], loc: Sequence[str | int]) -> list[str]:
    """Valid keys of the section that contains ``loc[-1]``, for 'did you mean' hints."""
    current: Any = model
    for part in loc[:-1]:
        if not (isinstance(current, type) and issubclass(current, BaseModel)):
            return []
        field_info = current.model_fields.get(str(part))
        if field_info is None:
            return []
        current = _section_type(field_info.annotation)
    if isinstance(current, type) and issubclass(current, BaseModel):
        return list(current.model_fields)
    return []


def _section_type(annotation: Any) -> Any:
    """A field's section model, also where the section is optional (``InitTeacherSection | None``)."""
    for arg in typing.get_args(annotation):
        if isinstance(arg, type) and issubclass(arg, BaseModel):
            return arg
    return annotation


def format_validation_error(exc: ValidationError, model: type[BaseModel], prefix: Sequence[str] = ()) -> list[str]:
    problems = []
    for err in exc.errors(include_url=False):
        loc = [str(p) for p in err["loc"]]
        dotted = ".".join([*prefix, *loc]) or "(top level)"
        kind = err["type"]
        if kind == "extra_forbidden":
            valid = [f for f in _fields_at(model, loc) if f != "name" or not prefix]
            close = difflib.get_close_matches(loc[-1], valid, n=1, cutoff=0.6)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            listing = f" (valid keys: {', '.join(valid)})" if valid and not close else ""
            problems.append(f"{dotted}: unknown key{hint}{listing}")
        elif kind == "missing":
            problems.append(f"{dotted}: required field is missing")
        else:
            found = f", found {_describe(err['input'])}" if "input" in err else ""
            message = err["msg"]
            if message.startswith("Value error, "):
                message = message[len("Value error, ") :]
            problems.append(f"{dotted}: {message}{found}")
    return problems


def _resolve_plugin(recipe: Recipe, section: Literal["env", "decoder"], kind: registry.PluginKind) -> PluginConfig:
    plugin_section: PluginSection = getattr(recipe, section)
    try:
        config = registry.load_config(kind, plugin_section.name)
    except registry.PluginError as exc:
        raise RecipeError("recipe", [f"{section}.name: {exc}"]) from None
    options = dict(plugin_section.model_extra or {})
    try:
        return config.model_validate(options)
    except ValidationError as exc:
        raise RecipeError("recipe", format_validation_error(exc, config, prefix=[section])) from None


def resolve_recipe(data: Mapping[str, Any], source: str = "recipe") -> Recipe:
    """Validate raw recipe data (after extends and overrides) into a :class:`Recipe`."""
    try:
        recipe = Recipe.model_validate(data)
    except ValidationError as exc:
        raise RecipeError(source, format_validation_error(exc, Recipe)) from None
    problems: list[str] = []
    configs: dict[str, PluginConfig] = {}
    for section, kind in (("env", "env"), ("decoder", "decoder")):
        try:
            configs[section] = _resolve_plugin(recipe, section, kind)  # type: ignore[arg-type]
        except RecipeError as exc:
            problems.extend(exc.problems)
    if problems:
        raise RecipeError(source, problems)
    recipe._env_config = configs["env"]
    recipe._decoder_config = configs["decoder"]
    return recipe


def load_recipe(path: str | Path, overrides: Sequence[str] = (), overlays: Sequence[str | Path] = ()) -> Recipe:
    """Load, merge ``extends`` and ``overlays``, apply ``--set`` overrides and validate; raises
    :class:`RecipeError`."""
    raw = apply_overrides(load_layers(path, overlays), overrides)
    source = " + ".join(str(p) for p in (path, *overlays))
    return resolve_recipe(raw, source=source)
