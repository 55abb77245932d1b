"""Shared test helpers: headless rendering, and throw-away plugin distributions."""

from __future__ import annotations

import os
import sys
import textwrap
from pathlib import Path

import pytest
import torch

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
# Small test models are fastest, and far steadier on a busy 2-core machine, on one intra-op thread.
torch.set_num_threads(1)

REPO = Path(__file__).resolve().parents[1]


def write_plugin_distribution(
    root: Path, dist_name: str, module: str, source: str, entry_points: dict[str, dict[str, str]]
) -> Path:
    """Install a throw-away distribution into ``root``: a module plus the ``.dist-info`` pip would write.

    ``importlib.metadata`` discovers it once ``root`` is on ``sys.path`` (or PYTHONPATH, for subprocesses),
    exactly as it discovers a pip-installed third-party plugin.
    """
    root.mkdir(parents=True, exist_ok=True)
    (root / f"{module}.py").write_text(textwrap.dedent(source))
    info = root / f"{dist_name.replace('-', '_')}-0.0.1.dist-info"
    info.mkdir(exist_ok=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist_name}\nVersion: 0.0.1\n")
    lines = []
    for group, eps in entry_points.items():
        lines.append(f"[{group}]")
        lines.extend(f"{name} = {target}" for name, target in eps.items())
        lines.append("")
    (info / "entry_points.txt").write_text("\n".join(lines))
    (info / "RECORD").write_text("")
    return root


FAKE_ENV_SOURCE = """
from fodmp_cli.api import ActionMapping, EnvPlugin, EnvSpec, Expert, PluginConfig
import numpy as np


class FakeConfig(PluginConfig):
    size: int = 3
    speed: float = 1.0


class FakeExpert(Expert):
    def act(self, obs, info, env):
        return np.zeros(2)


class FakeEnvPlugin(EnvPlugin):
    Config = FakeConfig

    def spec(self):
        return EnvSpec(
            gym_id="fake/Fake-v0", control_dt=0.1, max_episode_steps=5, record_shapes={"state": (2,)},
            obs_key="state", action_dim=2, action_mapping=ActionMapping(trajectory="action", trajectory_dim=2),
        )

    def make_env(self, render_mode=None, **kwargs):
        raise RuntimeError("not needed for recipe tests")

    def make_expert(self):
        return FakeExpert()

    def record(self, obs, info):
        return {"state": np.asarray(obs, dtype=np.float32)}

    def trajectory_target(self, record, action):
        return action

    def action_from_plan(self, pos, vel, record):
        return pos

    def measured_trajectory_state(self, record):
        return record["state"], np.zeros(2)
"""


@pytest.fixture
def fake_env_plugin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A third-party distribution registering env ``fake`` (and a broken env ``broken``)."""
    root = write_plugin_distribution(
        tmp_path / "site",
        "fodmp-fake-plugin",
        "fodmp_fake_plugin",
        FAKE_ENV_SOURCE,
        {"fodmp.envs": {"fake": "fodmp_fake_plugin:FakeEnvPlugin", "broken": "fodmp_fake_plugin:Missing"}},
    )
    monkeypatch.syspath_prepend(str(root))
    yield root
    sys.modules.pop("fodmp_fake_plugin", None)
