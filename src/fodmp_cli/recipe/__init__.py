"""Recipes: one typed tree of every setting (``sections``), loaded from YAML with readable errors (``loading``).

A recipe file may ``extends:`` other files (resolved relative to it, deep-merged in order, the extending file
winning), and the CLI applies dotted overrides (``--set teacher.steps=200``) on top. Plugin sections (``env:`` and
``decoder:``) are validated by the plugin's own pydantic ``Config`` model, found through the entry-point registry.
"""

from fodmp_cli.recipe.loading import (
    RecipeError,
    apply_overrides,
    deep_merge,
    format_validation_error,
    load_raw,
    load_recipe,
    parse_override,
    resolve_recipe,
)
from fodmp_cli.recipe.sections import (
    DataSection,
    DistillOptimSection,
    DistillSection,
    EvalSection,
    HorizonSection,
    InitTeacherSection,
    NetworkSection,
    OptimSection,
    PluginSection,
    Recipe,
    RolloutsSection,
    Section,
    ServeSection,
    TeacherSection,
    TlsSection,
)

__all__ = [
    "DataSection",
    "DistillOptimSection",
    "DistillSection",
    "EvalSection",
    "HorizonSection",
    "InitTeacherSection",
    "NetworkSection",
    "OptimSection",
    "PluginSection",
    "Recipe",
    "RecipeError",
    "RolloutsSection",
    "Section",
    "ServeSection",
    "TeacherSection",
    "TlsSection",
    "apply_overrides",
    "deep_merge",
    "format_validation_error",
    "load_raw",
    "load_recipe",
    "parse_override",
    "resolve_recipe",
]
