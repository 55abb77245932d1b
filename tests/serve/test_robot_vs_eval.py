"""Slow: on the same seeds, ``fodmp robot`` in real time against ``fodmp serve`` reaches the success rate
of ``fodmp eval`` within sampling noise.

The tiny student of the fast suite succeeds ~never, so this only means something with a trained one:

    FODMP_SERVE_STUDENT=runs/metaworld-push/student FODMP_SERVE_RECIPE=recipes/metaworld-push.yaml \
        pytest -m slow tests/serve/test_robot_vs_eval.py

(``FODMP_SERVE_EPISODES``, default 20, sets the episode count). Without the variables it runs the tiny one.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import pytest
from serve_support import RECIPE, free_port, tiny_student

from fodmp_cli import registry
from fodmp_cli.artifacts import file_sha256
from fodmp_cli.recipe import load_recipe
from fodmp_cli.runtime.policy import Policy
from fodmp_cli.runtime.policy_file import resolve_policy_path
from fodmp_cli.serve.robot import Robot, RobotSettings
from fodmp_cli.serve.server import PolicyServer
from fodmp_cli.serve.zenoh_config import ZenohSettings
from fodmp_cli.stages.evaluate import evaluate


@pytest.mark.slow
@pytest.mark.parametrize("latency", ["0", "measured"])
def test_realtime_robot_success_matches_eval(tmp_path_factory: pytest.TempPathFactory, latency: str) -> None:
    """In lockstep and in simulated time at the policy's measured latency (the one executor both run: a real-time
    robot's plans arrive after their round trip, an eval's after their compute time, each a lead ahead)."""
    given = os.environ.get("FODMP_SERVE_STUDENT")
    student = resolve_policy_path(Path(given)) if given else tiny_student(tmp_path_factory)
    recipe = load_recipe(os.environ.get("FODMP_SERVE_RECIPE", str(RECIPE)))
    episodes = int(os.environ.get("FODMP_SERVE_EPISODES", "20"))
    seed = 3_000_000
    out = tmp_path_factory.mktemp("eval") / "eval.json"
    evaluated = evaluate(
        student, episodes=episodes, seed=seed, max_steps=recipe.eval.max_steps, out=out, quiet=True, latency=latency
    )

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    server = PolicyServer(
        Policy.from_file(student),
        student,
        file_sha256(student),
        ZenohSettings("peer", (endpoint,)),
        log=lambda line: None,
    )
    plugin = registry.load_env(recipe.env.name)(recipe.env_config)
    with server:
        robot = Robot(
            plugin,
            recipe.env.name,
            recipe.env_config.model_dump(mode="json"),
            ZenohSettings("peer", (), (endpoint,)),
            RobotSettings(
                episodes=episodes, seed=seed, realtime_factor=1.0, quiet=True, max_steps=recipe.eval.max_steps
            ),
        )
        report = robot.run()
    assert report["seeds"] == evaluated["seeds"]
    assert report["ticks"]["held"] <= 0.01 * report["ticks"]["total"]  # a healthy local server keeps up
    p_eval, p_robot = evaluated["success_rate"], report["success_rate"]
    pooled = (p_eval + p_robot) / 2
    # Two binomial proportions over the same seeds: 3 standard errors of their difference, plus one episode.
    noise = 3 * math.sqrt(2 * pooled * (1 - pooled) / episodes) + 1 / episodes
    assert abs(p_eval - p_robot) <= noise, (p_eval, p_robot, noise)
