"""benchmarks/methods.py: which recipe each method is trained from, and what it refuses before training."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO

SCRIPT = REPO / "benchmarks" / "methods.py"
sys.path.insert(0, str(SCRIPT.parent))  # methods.py imports its sibling table.py as a top-level module
import methods  # noqa: E402


def _args(*overrides: str) -> argparse.Namespace:
    return argparse.Namespace(set=list(overrides))


@pytest.mark.parametrize(
    ("recipe", "dp_recipe", "overlays"),
    [("pusht.yaml", "pusht-dp.yaml", []), ("metaworld-reach.yaml", "metaworld-reach.yaml", [methods.DP_OVERLAY])],
)
def test_the_shipped_dp_recipes_share_task_data_and_horizon(recipe: str, dp_recipe: str, overlays: list) -> None:
    """A DP recipe of its own, or the DP overlay, may change the teacher, never what the methods are compared on."""
    data = methods._data_of(str(REPO / "recipes" / recipe), _args())
    assert data == methods._data_of(str(REPO / "recipes" / dp_recipe), _args(), overlays)
    assert data != methods._data_of(str(REPO / "recipes" / dp_recipe), _args("horizon.act=2"), overlays)


@pytest.mark.parametrize(
    ("dp_recipes", "message"),
    [
        (["pusht-tiny.yaml"], "pusht-tiny.yaml: its name, env, horizon, eval differ from"),
        (["metaworld-reach-tiny.yaml", "metaworld-reach-tiny.yaml"], "--dp-recipes names 2 recipes for 1 --recipes"),
        (["no-such.yaml"], "no-such.yaml: file not found"),
    ],
)
def test_dp_recipes_that_cannot_be_compared_are_refused_before_any_stage(
    tmp_path: Path, dp_recipes: list[str], message: str
) -> None:
    recipes = REPO / "recipes"
    command = [sys.executable, str(SCRIPT), "--recipes", str(recipes / "metaworld-reach-tiny.yaml"), "--dp-recipes"]
    done = subprocess.run(
        [*command, *(str(recipes / r) for r in dp_recipes), "--out", str(tmp_path / "m.json")],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2 and message in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "runs").exists() and not (tmp_path / "m.json").exists()
