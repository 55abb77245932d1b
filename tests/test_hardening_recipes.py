"""Recipes built to break the reader, and values that validated but crashed later: each is refused where the recipe
is read, quickly, with a message naming the file or field (exit 2), never a traceback or a hang."""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from fodmp_cli.cli import main
from fodmp_cli.data.seeds import SEED_MODULUS
from fodmp_cli.recipe import RecipeError, load_recipe
from fodmp_cli.recipe.loading import MAX_RECIPE_BYTES, MAX_YAML_DEPTH, MAX_YAML_VALUES
from fodmp_cli.recipe.sections import MAX_COLLECT_EPISODES
from fodmp_cli.stages.collect import MAX_ATTEMPTS_PER_EPISODE

REPO = Path(__file__).resolve().parents[1]
RECIPE = REPO / "recipes" / "metaworld-reach-tiny.yaml"
#: a refusal that takes longer than this is a hang (no test here measures speed)
HANG_SECONDS = 60.0


def finishes(call: Callable[[], Any]) -> Any:
    """``call()`` in a thread, failing the test if it does not return: a refusal must never block (a FIFO)."""
    out: dict[str, Any] = {}

    def run() -> None:
        try:
            out["value"] = call()
        except BaseException as exc:  # handed to the test thread below
            out["error"] = exc

    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    worker.join(HANG_SECONDS)
    assert not worker.is_alive(), "did not return: the reader blocked or expanded without bound"
    if "error" in out:
        raise out["error"]
    return out["value"]


def refused(path: Path, *args: str) -> str:
    with pytest.raises(RecipeError) as exc:
        finishes(lambda: load_recipe(path, list(args)))
    return str(exc.value)


def bomb(levels: int) -> str:
    lines = ["a: &a [x, x, x, x, x, x, x, x, x]"]
    for i, name in enumerate("bcdefghi"[: levels - 1]):
        previous = "abcdefghi"[i]
        lines.append(f"{name}: &{name} [{', '.join(['*' + previous] * 9)}]")
    return "\n".join(lines)


YAML_CASES: list[tuple[str, str, str]] = [
    ("alias bomb of 9^9 values", bomb(9) + "\nname: x\nenv: {name: metaworld}\nteacher: *i\n", "aliases expand"),
    ("alias bomb of 9^6 values", bomb(6) + "\nname: x\nenv: {name: metaworld}\n", "aliases expand"),
    ("self-referencing alias", "name: &n [*n]\nenv: {name: metaworld}\n", "alias *n refers to a node that contains"),
    ("alias inside its mapping", "env: &e {name: metaworld, inner: *e}\nname: x\n", "alias *e refers"),
    ("20000 nested lists", "name: x\nteacher: " + "[" * 20000 + "]" * 20000 + "\n", "nested deeper than"),
    ("20000 nested maps", "name: x\nteacher: " + "{a: " * 20000 + "1" + "}" * 20000 + "\n", "nested deeper than"),
    ("600 indented levels", "name: x\n" + "".join("  " * i + f"k{i}:\n" for i in range(600)), "nested deeper than"),
    ("python tag", "name: !!python/object/apply:os.system ['true']\n", "could not determine a constructor"),
]


@pytest.mark.parametrize(("label", "text", "message"), YAML_CASES, ids=[c[0] for c in YAML_CASES])
def test_hostile_yaml_is_refused_naming_the_file(tmp_path: Path, label: str, text: str, message: str) -> None:
    path = tmp_path / "recipe.yaml"
    path.write_text(text)
    problem = refused(path)
    assert message in problem and str(path) in problem, problem


def test_the_bounds_leave_room_for_real_recipes() -> None:
    recipe = load_recipe(REPO / "recipes" / "metaworld-push.yaml", overlays=[REPO / "recipes" / "overlays" / "dp.yaml"])
    assert recipe.name and MAX_YAML_DEPTH >= 16 and MAX_YAML_VALUES >= 10_000 and MAX_RECIPE_BYTES >= 100_000


@pytest.mark.parametrize("where", ["recipe", "extends", "overlay"])
def test_a_fifo_is_refused_without_blocking(tmp_path: Path, where: str) -> None:
    fifo = tmp_path / "pipe.yaml"
    os.mkfifo(fifo)
    if where == "recipe":
        problem = refused(fifo)
    elif where == "extends":
        (tmp_path / "child.yaml").write_text(f"extends: {fifo}\nname: x\nenv: {{name: metaworld}}\n")
        problem = refused(tmp_path / "child.yaml")
    else:
        with pytest.raises(RecipeError) as exc:
            finishes(lambda: load_recipe(RECIPE, overlays=[fifo]))
        problem = str(exc.value)
    assert f"{fifo}: is not a regular file" in problem


def test_devices_and_huge_files_are_refused_before_reading(tmp_path: Path) -> None:
    assert "is not a regular file" in refused(Path("/dev/zero"))
    huge = tmp_path / "huge.yaml"
    huge.write_text("name: x\n" + "# padding\n" * (MAX_RECIPE_BYTES // 10 + 1))
    assert f"a recipe file is at most {MAX_RECIPE_BYTES} bytes" in refused(huge)


@pytest.mark.parametrize("value", ["&a [*a]", "[" * 20000, bomb(7).replace("\n", ", ").join("{}")])
def test_set_values_go_through_the_same_bounds(value: str) -> None:
    assert "--set teacher.steps: refused" in refused(RECIPE, f"teacher.steps={value}")


def test_a_set_value_that_is_not_yaml_is_still_taken_literally() -> None:
    assert "teacher.steps: Input should be a valid integer" in refused(RECIPE, "teacher.steps=[1, 2")


VALUE_CASES: list[tuple[str, str]] = [
    ("teacher.optim.betas=[2,3]", "teacher.optim.betas.0: Input should be less than 1"),
    ("distill.optim.betas=[0.9,1.5]", "distill.optim.betas.1: Input should be less than 1"),
    ("teacher.optim.lr=.inf", "teacher.optim.lr: Input should be a finite number"),
    ("teacher.optim.lr=.nan", "teacher.optim.lr: Input should be a finite number"),
    ("teacher.sigma_max=.inf", "teacher.sigma_max: Input should be a finite number"),
    ("data.val_fraction=.nan", "data.val_fraction: Input should be a finite number"),
    (f"seed={2**64 + 1}", "seed: Input should be less than or equal to 4294967295"),
    (f"eval.seed={2**32 - 1}", "eval seeds 4294967295..4294967296 pass 4294967295"),
    ("data.episodes=1000000", f"data.episodes: Input should be less than or equal to {MAX_COLLECT_EPISODES}"),
    ("data.workers=100000", "data.workers: Input should be less than or equal to 256"),
    ("distill.grid_size=1000000000", "distill.grid_size: Input should be less than or equal to 10000"),
    ("eval.episodes=1000000000", "eval.episodes: Input should be less than or equal to 1000000"),
]


@pytest.mark.parametrize(("setting", "message"), VALUE_CASES, ids=[c[0] for c in VALUE_CASES])
def test_values_that_crashed_later_are_refused_where_the_recipe_is_read(setting: str, message: str) -> None:
    assert message in refused(RECIPE, setting)


def test_collect_can_always_draw_its_attempts() -> None:
    # 5 attempts per episode from distinct seeds: the cap is what the seed scheme allows
    assert MAX_COLLECT_EPISODES == (SEED_MODULUS - 1) // MAX_ATTEMPTS_PER_EPISODE


def test_the_cli_answers_exit_2_with_the_field(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["validate", str(RECIPE), "--set", "teacher.optim.betas=[2,3]"]) == 2
    assert "teacher.optim.betas" in capsys.readouterr().err
