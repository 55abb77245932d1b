"""The ``chunk`` decoder's (empty) recipe section, importable without torch."""

from __future__ import annotations

from fodmp_cli.api import PluginConfig


class ChunkConfig(PluginConfig):
    """The chunk decoder has no options of its own."""
