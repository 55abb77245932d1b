"""Plugin discovery through ``importlib.metadata`` entry points.

Core never imports a plugin by name: every decoder and env, built in or third party, is found in the
entry-point groups ``fodmp.decoders`` and ``fodmp.envs``.

A plugin may also declare its ``Config`` class alone, under the same name in ``fodmp.decoder_configs`` or
``fodmp.env_configs``, in a module that does not import torch: :func:`load_config` then validates a recipe section
without importing the plugin class (a decoder's imports torch, seconds of start-up for ``fodmp validate``). Only a
declaration from the plugin's own distribution counts. Declared or not, the plugin class's ``Config`` is the truth:
:func:`load` refuses a plugin whose declared config is another class, so a wrong declaration passes ``validate`` at
worst and is refused by the first command that loads the plugin.
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points
from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:
    from fodmp_cli.api import Decoder, EnvPlugin, PluginConfig

DECODER_GROUP = "fodmp.decoders"
ENV_GROUP = "fodmp.envs"
PluginKind = Literal["decoder", "env"]
_GROUPS: dict[PluginKind, str] = {"decoder": DECODER_GROUP, "env": ENV_GROUP}
_CONFIG_GROUPS: dict[PluginKind, str] = {"decoder": "fodmp.decoder_configs", "env": "fodmp.env_configs"}
#: the base class each kind of plugin subclasses, by its name in fodmp_cli.api
_BASES: dict[PluginKind, str] = {"decoder": "Decoder", "env": "EnvPlugin"}


class PluginError(LookupError):
    """A plugin is unknown, fails to import, or is not the right kind of class."""


@dataclass(frozen=True)
class PluginInfo:
    kind: PluginKind
    name: str
    target: str  # "module:attr" as declared in the entry point
    module: str
    distribution: str | None
    version: str | None

    def as_dict(self) -> dict[str, str | None]:
        return {
            "kind": self.kind,
            "name": self.name,
            "target": self.target,
            "module": self.module,
            "distribution": self.distribution,
            "version": self.version,
        }


def _entry_points(kind: PluginKind, groups: Mapping[PluginKind, str] = _GROUPS) -> dict[str, EntryPoint]:
    found: dict[str, EntryPoint] = {}
    for ep in entry_points(group=groups[kind]):
        # Several installed copies can declare the same name (e.g. an editable install beside a stale
        # dist-info); the first one importlib.metadata reports wins, as it is the one on sys.path first.
        found.setdefault(ep.name, ep)
    return found


def _distribution(ep: EntryPoint) -> str | None:
    """The name of the distribution declaring ``ep`` (None for one found without distribution metadata)."""
    return ep.dist.metadata["Name"] if ep.dist is not None else None


def available(kind: PluginKind) -> list[PluginInfo]:
    infos = []
    for name, ep in sorted(_entry_points(kind).items()):
        dist = ep.dist
        infos.append(
            PluginInfo(
                kind=kind,
                name=name,
                target=ep.value,
                module=ep.module,
                distribution=_distribution(ep),
                version=dist.version if dist is not None else None,
            )
        )
    return infos


def names(kind: PluginKind) -> list[str]:
    return sorted(_entry_points(kind))


def load(kind: PluginKind, name: str) -> type:
    """The plugin class registered as ``name``; a PluginError with suggestions if there is none."""
    eps = _entry_points(kind)
    if name not in eps:
        close = difflib.get_close_matches(name, list(eps), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        known = ", ".join(sorted(eps)) or "none installed"
        raise PluginError(f"unknown {kind} {name!r}{hint}; available: {known}")
    ep = eps[name]
    try:
        cls = ep.load()
    except Exception as exc:  # a broken third-party plugin must not take the CLI down with a traceback
        raise PluginError(f"{kind} plugin {name!r} ({ep.value}) failed to import: {exc}") from exc
    # The api's decoder contract imports torch: looked up only here, once a plugin is loaded (which imported it itself),
    # so listing plugins or printing help never imports torch.
    from fodmp_cli import api

    base = getattr(api, _BASES[kind])
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise PluginError(f"{kind} plugin {name!r} ({ep.value}) is not a subclass of fodmp_cli.api.{base.__name__}")
    declared = _declared_config(kind, name)
    if declared is not None and _load_declared_config(kind, name, declared) is not cls.Config:
        raise PluginError(
            f"{kind} plugin {name!r}: {_CONFIG_GROUPS[kind]} declares {declared.value}, which is not "
            f"{ep.value}.Config ({cls.Config.__module__}:{cls.Config.__qualname__}); declare the class's own Config"
        )
    return cls


def _declared_config(kind: PluginKind, name: str) -> EntryPoint | None:
    """The config entry point declared for plugin ``name`` by the plugin's own distribution, if any."""
    declared = _entry_points(kind, _CONFIG_GROUPS).get(name)
    plugin = _entry_points(kind).get(name)
    if declared is None or plugin is None or _distribution(declared) != _distribution(plugin):
        return None
    return declared


def _load_declared_config(kind: PluginKind, name: str, ep: EntryPoint) -> type[PluginConfig]:
    try:
        config = ep.load()
    except Exception as exc:  # as in load(): a broken third-party plugin gets a message, not a traceback
        raise PluginError(f"{kind} plugin {name!r}: its config ({ep.value}) failed to import: {exc}") from exc
    from fodmp_cli.api import PluginConfig  # pydantic only (see load() on why it is looked up here)

    if not (isinstance(config, type) and issubclass(config, PluginConfig)):
        raise PluginError(f"{kind} plugin {name!r}: {ep.value} is not a subclass of fodmp_cli.api.PluginConfig")
    return config


def load_config(kind: PluginKind, name: str) -> type[PluginConfig]:
    """The ``Config`` class of the plugin registered as ``name``: the one declared in the kind's config group when
    the plugin's own distribution declares it (importing no more than its module), else the plugin class's own
    (importing the plugin). A config declared by another distribution than the plugin's is not trusted with it."""
    declared = _declared_config(kind, name)
    return load(kind, name).Config if declared is None else _load_declared_config(kind, name, declared)


def load_decoder(name: str) -> type[Decoder]:
    return load("decoder", name)


def load_env(name: str) -> type[EnvPlugin]:
    return load("env", name)
