"""The base of every plugin's ``Config``: the pydantic model its recipe section (``env:`` or ``decoder:``, minus
``name``) is validated against, so typos in plugin fields are caught with the same messages as core fields.

Imports pydantic only: validating a recipe (``fodmp validate``) must not pay for torch or a simulator.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict

__all__ = ["PluginConfig"]


class PluginConfig(BaseModel):
    """Base for plugin config models: unknown keys are errors, values are validated strictly enough."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)
