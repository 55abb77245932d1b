"""Plugin discovery through entry points, built in and third party alike."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from fodmp_cli import registry
from fodmp_cli.api import Decoder, EnvPlugin


def test_builtin_decoders_are_discovered() -> None:
    names = registry.names("decoder")
    assert {"prodmp", "bspline", "chunk"} <= set(names)
    for info in registry.available("decoder"):
        if info.name in {"prodmp", "bspline", "chunk"}:
            assert info.distribution == "fodmp"
    assert issubclass(registry.load_decoder("chunk"), Decoder)


def test_third_party_env_plugin_is_discovered(fake_env_plugin: Path) -> None:
    infos = {i.name: i for i in registry.available("env")}
    assert infos["fake"].distribution == "fodmp-fake-plugin"
    assert infos["fake"].module == "fodmp_fake_plugin"
    cls = registry.load_env("fake")
    assert issubclass(cls, EnvPlugin)
    plugin = cls(cls.Config())
    assert plugin.spec().obs_key == "state"


def test_unknown_and_broken_plugins_raise_plugin_error(fake_env_plugin: Path) -> None:
    with pytest.raises(registry.PluginError, match="did you mean 'fake'"):
        registry.load_env("fakee")
    with pytest.raises(registry.PluginError, match="failed to import"):
        registry.load_env("broken")


def test_plugin_that_is_not_a_plugin_class_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from conftest import write_plugin_distribution

    root = write_plugin_distribution(
        tmp_path / "site2",
        "not-a-plugin",
        "not_a_plugin",
        "class Thing:\n    pass\n",
        {"fodmp.decoders": {"thing": "not_a_plugin:Thing"}},
    )
    monkeypatch.syspath_prepend(str(root))
    with pytest.raises(registry.PluginError, match=r"not a subclass of fodmp_cli\.api\.Decoder"):
        registry.load_decoder("thing")


def test_cli_plugins_json_lists_builtin_and_third_party(fake_env_plugin: Path) -> None:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(fake_env_plugin), os.environ.get("PYTHONPATH", "")]))
    result = subprocess.run(
        [sys.executable, "-m", "fodmp_cli", "plugins", "--json"], capture_output=True, text=True, env=env, timeout=120
    )
    assert result.returncode == 0, result.stderr
    listing = json.loads(result.stdout)
    decoders = {d["name"]: d for d in listing["decoders"]}
    assert {"prodmp", "bspline", "chunk"} <= set(decoders)
    assert decoders["prodmp"]["module"] == "fodmp_prodmp"
    envs = {e["name"]: e for e in listing["envs"]}
    assert envs["fake"]["distribution"] == "fodmp-fake-plugin"


def test_cli_version() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "fodmp_cli", "--version"], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0
    assert result.stdout.startswith("fodmp ")


@pytest.mark.parametrize("name", ["prodmp", "bspline", "chunk"])
def test_a_declared_config_is_the_plugin_classes_own(name: str) -> None:
    assert registry.load_config("decoder", name) is registry.load_decoder(name).Config


def test_an_env_without_a_declared_config_uses_its_classes(fake_env_plugin: Path) -> None:
    assert registry.load_config("env", "fake") is registry.load_env("fake").Config


CONFIGURED_SOURCE = """
class Other(PluginConfig):
    pass


class NotAConfig:
    pass
"""


def _configured(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, target: str) -> None:
    """A distribution registering env ``configured`` and declaring ``target`` as its config."""
    from conftest import FAKE_ENV_SOURCE, write_plugin_distribution

    root = write_plugin_distribution(
        tmp_path / "site3",
        "fodmp-configured",
        "fodmp_configured",
        FAKE_ENV_SOURCE + CONFIGURED_SOURCE,
        {
            "fodmp.envs": {"configured": "fodmp_configured:FakeEnvPlugin"},
            "fodmp.env_configs": {"configured": target},
        },
    )
    monkeypatch.syspath_prepend(str(root))


@pytest.fixture
def forget_configured() -> Iterator[None]:
    yield
    sys.modules.pop("fodmp_configured", None)


def test_a_declared_config_is_used_without_the_plugin(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, forget_configured: None
) -> None:
    _configured(tmp_path, monkeypatch, "fodmp_configured:FakeConfig")
    config = registry.load_config("env", "configured")
    assert config.__name__ == "FakeConfig" and config is registry.load_env("configured").Config


@pytest.mark.parametrize(
    ("target", "message"),
    [
        ("fodmp_configured:Other", r"declares fodmp_configured:Other, which is not fodmp_configured:FakeEnvPlugin"),
        ("fodmp_configured:NotAConfig", r"is not a subclass of fodmp_cli\.api\.PluginConfig"),
        ("fodmp_configured:Missing", r"its config \(fodmp_configured:Missing\) failed to import"),
    ],
)
def test_a_declared_config_that_is_not_the_classes_is_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, forget_configured: None, target: str, message: str
) -> None:
    _configured(tmp_path, monkeypatch, target)
    with pytest.raises(registry.PluginError, match=message):
        registry.load_env("configured")
    if not target.endswith(":Other"):  # a wrong class passes validate at worst; a broken one fails it too
        with pytest.raises(registry.PluginError, match=message):
            registry.load_config("env", "configured")


def test_a_config_declared_by_another_distribution_is_ignored(
    fake_env_plugin: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from conftest import write_plugin_distribution

    root = write_plugin_distribution(
        tmp_path / "site4",
        "fodmp-squatter",
        "fodmp_squatter",
        "from fodmp_cli.api import PluginConfig\n\nclass Squat(PluginConfig):\n    pass\n",
        {"fodmp.env_configs": {"fake": "fodmp_squatter:Squat"}},
    )
    monkeypatch.syspath_prepend(str(root))
    assert registry.load_config("env", "fake") is registry.load_env("fake").Config
    assert "fodmp_squatter" not in sys.modules
