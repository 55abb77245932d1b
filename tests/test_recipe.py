"""Recipe loading: extends, overrides, plugin sections, and readable errors for bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO
from fodmp_cli.recipe import RecipeError, apply_overrides, deep_merge, load_recipe
from fodmp_cli.stages.distill import _weight_shape

BASE = "name: demo\nseed: 3\nenv:\n  name: fake\n  size: 5\n"


def write(tmp_path: Path, text: str, name: str = "recipe.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def problems_of(path: Path, overrides: list[str] | None = None) -> str:
    with pytest.raises(RecipeError) as info:
        load_recipe(path, overrides or [])
    return str(info.value)


@pytest.mark.usefixtures("fake_env_plugin")
class TestValidRecipes:
    def test_defaults_and_plugin_config_resolved(self, tmp_path: Path) -> None:
        recipe = load_recipe(write(tmp_path, BASE))
        resolved = recipe.resolved()
        assert resolved["env"] == {"name": "fake", "size": 5, "speed": 1.0}
        assert resolved["decoder"]["name"] == "prodmp"
        assert resolved["horizon"] == {"obs": 2, "pred": 16, "act": 8}
        assert recipe.env_config.size == 5
        assert recipe.path(recipe.data.path) == Path("runs/demo/data.zarr")
        json.dumps(resolved)  # JSON-able

    def test_extends_deep_merges_and_child_wins(self, tmp_path: Path) -> None:
        write(tmp_path, BASE + "teacher:\n  steps: 100\n  optim:\n    lr: 0.01\n", "base.yaml")
        child = write(tmp_path, "extends: base.yaml\nname: child\nteacher:\n  optim:\n    lr: 0.5\n")
        recipe = load_recipe(child)
        assert recipe.name == "child"
        assert recipe.seed == 3
        assert recipe.teacher.steps == 100
        assert recipe.teacher.optim.lr == 0.5
        assert recipe.env_config.size == 5

    def test_overrides_parse_yaml_values(self, tmp_path: Path) -> None:
        recipe = load_recipe(
            write(tmp_path, BASE),
            ["teacher.steps=200", "env.speed=2.5", "serve.listen=[tcp/127.0.0.1:9000]", "data.keep_failures=true"],
        )
        assert recipe.teacher.steps == 200
        assert recipe.env_config.speed == 2.5
        assert recipe.serve.listen == ["tcp/127.0.0.1:9000"]
        assert recipe.data.keep_failures is True

    def test_section_digest_tracks_only_named_sections(self, tmp_path: Path) -> None:
        path = write(tmp_path, BASE)
        a = load_recipe(path)
        b = load_recipe(path, ["teacher.steps=7"])
        c = load_recipe(path, ["env.size=9"])
        assert a.section_digest(["env", "data"]) == b.section_digest(["env", "data"])
        assert a.section_digest(["env", "data"]) != c.section_digest(["env", "data"])
        assert a.section_digest(["teacher"]) != b.section_digest(["teacher"])

    def test_deep_merge_does_not_mutate_inputs(self) -> None:
        base = {"a": {"b": 1, "c": [1]}}
        top = {"a": {"b": 2}}
        merged = deep_merge(base, top)
        assert merged == {"a": {"b": 2, "c": [1]}}
        assert base == {"a": {"b": 1, "c": [1]}}
        assert apply_overrides(base, ["a.d=3"])["a"]["d"] == 3 and "d" not in base["a"]


@pytest.mark.usefixtures("fake_env_plugin")
class TestBadRecipes:
    """Each case names the file, the dotted path, what was expected and what was found."""

    def test_missing_file(self, tmp_path: Path) -> None:
        assert "file not found" in problems_of(tmp_path / "nope.yaml")

    def test_invalid_yaml_reports_line(self, tmp_path: Path) -> None:
        msg = problems_of(write(tmp_path, "name: x\nenv: [unclosed\n"))
        assert "invalid YAML" in msg and "line" in msg and "recipe.yaml" in msg

    def test_top_level_not_a_mapping(self, tmp_path: Path) -> None:
        assert "expected a mapping at the top level, found list" in problems_of(write(tmp_path, "- a\n- b\n"))

    def test_empty_file(self, tmp_path: Path) -> None:
        assert "is empty" in problems_of(write(tmp_path, ""))

    def test_unknown_top_level_key_suggests(self, tmp_path: Path) -> None:
        msg = problems_of(write(tmp_path, BASE + "teacer:\n  steps: 3\n"))
        assert "teacer: unknown key; did you mean 'teacher'?" in msg

    def test_unknown_nested_key_suggests(self, tmp_path: Path) -> None:
        msg = problems_of(write(tmp_path, BASE + "teacher:\n  stpes: 3\n"))
        assert "teacher.stpes: unknown key; did you mean 'steps'?" in msg

    def test_unknown_key_in_an_optional_section_suggests(self, tmp_path: Path) -> None:
        msg = problems_of(write(tmp_path, BASE + "distill:\n  init_teacher:\n    stpes: 3\n"))
        assert "distill.init_teacher.stpes: unknown key; did you mean 'steps'?" in msg

    def test_unknown_key_without_close_match_lists_valid_keys(self, tmp_path: Path) -> None:
        msg = problems_of(write(tmp_path, BASE + "horizon:\n  zzz: 3\n"))
        assert "horizon.zzz: unknown key (valid keys: obs, pred, act)" in msg

    def test_wrong_type_names_found_value(self, tmp_path: Path) -> None:
        msg = problems_of(write(tmp_path, BASE + "teacher:\n  steps: many\n"))
        assert "teacher.steps:" in msg and "integer" in msg and "'many'" in msg

    def test_out_of_range(self, tmp_path: Path) -> None:
        msg = problems_of(write(tmp_path, BASE + "data:\n  episodes: 0\n"))
        assert "data.episodes:" in msg and "greater than or equal to 1" in msg

    def test_cross_field_rule(self, tmp_path: Path) -> None:
        msg = problems_of(write(tmp_path, BASE + "horizon:\n  pred: 4\n  act: 8\n"))
        assert "horizon: act (8) must not exceed pred (4)" in msg

    def test_missing_required_section(self, tmp_path: Path) -> None:
        assert "env: required field is missing" in problems_of(write(tmp_path, "name: x\n"))

    def test_unknown_env_plugin_suggests(self, tmp_path: Path) -> None:
        msg = problems_of(write(tmp_path, "name: x\nenv:\n  name: fak\n"))
        assert "env.name: unknown env 'fak' (did you mean 'fake'?)" in msg

    def test_unknown_decoder_plugin(self, tmp_path: Path) -> None:
        msg = problems_of(write(tmp_path, BASE + "decoder:\n  name: prodnp\n"))
        assert "decoder.name: unknown decoder 'prodnp' (did you mean 'prodmp'?)" in msg

    def test_plugin_field_typo_validated_by_plugin_model(self, tmp_path: Path) -> None:
        msg = problems_of(write(tmp_path, "name: x\nenv:\n  name: fake\n  sze: 3\n"))
        assert "env.sze: unknown key; did you mean 'size'?" in msg

    def test_plugin_field_wrong_type(self, tmp_path: Path) -> None:
        msg = problems_of(write(tmp_path, "name: x\nenv:\n  name: fake\n  speed: fast\n"))
        assert "env.speed:" in msg and "'fast'" in msg

    def test_broken_plugin_import(self, tmp_path: Path) -> None:
        msg = problems_of(write(tmp_path, "name: x\nenv:\n  name: broken\n"))
        assert "failed to import" in msg and "broken" in msg

    def test_extends_missing_file(self, tmp_path: Path) -> None:
        assert "extends: file not found" in problems_of(write(tmp_path, "extends: gone.yaml\n" + BASE))

    def test_extends_cycle(self, tmp_path: Path) -> None:
        write(tmp_path, "extends: b.yaml\n" + BASE, "a.yaml")
        write(tmp_path, "extends: a.yaml\n", "b.yaml")
        assert "forms a cycle" in problems_of(tmp_path / "a.yaml")

    def test_bad_override_syntax(self, tmp_path: Path) -> None:
        assert "expected KEY.PATH=VALUE" in problems_of(write(tmp_path, BASE), ["teacher.steps"])

    def test_override_into_scalar(self, tmp_path: Path) -> None:
        msg = problems_of(write(tmp_path, BASE), ["seed.x=1"])
        assert "seed is a int, not a section" in msg

    def test_bad_name(self, tmp_path: Path) -> None:
        msg = problems_of(write(tmp_path, "name: 'a b/c'\nenv:\n  name: fake\n"))
        assert "name:" in msg and "pattern" in msg

    def test_several_problems_reported_together(self, tmp_path: Path) -> None:
        msg = problems_of(write(tmp_path, BASE + "teacher:\n  stpes: 1\ndata:\n  episodes: -1\n"))
        assert "teacher.stpes" in msg and "data.episodes" in msg


def run_cli(*args: str, env_path: Path | None = None) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    if env_path is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(env_path), env.get("PYTHONPATH", "")])
    return subprocess.run(
        [sys.executable, "-m", "fodmp_cli", *args], capture_output=True, text=True, env=env, timeout=120
    )


def test_cli_validate_prints_resolved_recipe(tmp_path: Path, fake_env_plugin: Path) -> None:
    path = write(tmp_path, BASE)
    result = run_cli("validate", str(path), "--set", "teacher.steps=11", "--json", env_path=fake_env_plugin)
    assert result.returncode == 0, result.stderr
    resolved = json.loads(result.stdout)
    assert resolved["teacher"]["steps"] == 11
    assert resolved["env"]["speed"] == 1.0


def test_cli_broken_recipe_exit_code_2_without_traceback(tmp_path: Path, fake_env_plugin: Path) -> None:
    path = write(tmp_path, BASE + "teacher:\n  stpes: 3\n")
    result = run_cli("validate", str(path), env_path=fake_env_plugin)
    assert result.returncode == 2
    assert "did you mean 'steps'" in result.stderr
    assert "Traceback" not in result.stderr
    assert result.stdout == ""


@pytest.mark.parametrize("path", sorted((REPO / "recipes").glob("*.yaml")), ids=lambda p: p.name)
def test_every_shipped_recipe_validates(path: Path) -> None:
    recipe = load_recipe(path)
    assert recipe.name and recipe.resolved()["env"]["name"] == recipe.env.name


@pytest.mark.parametrize("path", sorted((REPO / "recipes").glob("*.yaml")), ids=lambda p: p.name)
def test_every_shipped_student_starts_from_weights_of_its_shape(path: Path) -> None:
    """A student network of another shape than its teacher's would start from scratch (README, Distillation):
    a shipped recipe that names one names a teacher of its shape to initialise it (init_from) too, or has `fodmp
    run` train one (init_teacher, which takes the student's shape by construction)."""
    recipe = load_recipe(path)
    student = recipe.distill.network
    if student is None or recipe.distill.init_path is not None:
        return
    # The rule distill itself applies to decide whether the teacher's weights fit the student.
    assert _weight_shape(student.model_dump()) == _weight_shape(recipe.teacher.network.model_dump())


RECIPES = REPO / "recipes"
TASK_RECIPES = sorted(p for p in RECIPES.glob("*.yaml"))
OVERLAYS = sorted((RECIPES / "overlays").glob("*.yaml"))


@pytest.mark.parametrize("overlay", OVERLAYS, ids=lambda p: p.name)
@pytest.mark.parametrize("task", ["metaworld-push.yaml", "pusht.yaml"])
def test_every_overlay_composes_with_a_task(overlay: Path, task: str) -> None:
    alone, composed = load_recipe(RECIPES / task), load_recipe(RECIPES / task, overlays=[overlay])
    assert composed.name == alone.name and composed.resolved() != alone.resolved()


def test_every_shipped_recipe_file_is_documented() -> None:
    """Every recipe, base and overlay is used by a command docs/recipes.md shows (or a test it names)."""
    documented = (REPO / "docs" / "recipes.md").read_text(encoding="utf-8")
    missing = [
        str(p.relative_to(REPO)) for p in sorted(RECIPES.rglob("*.yaml")) if str(p.relative_to(REPO)) not in documented
    ]
    assert not missing, f"recipes docs/recipes.md does not mention: {missing}"


@pytest.mark.parametrize("path", sorted(RECIPES.rglob("*.yaml")), ids=lambda p: str(p.relative_to(RECIPES)))
def test_a_recipes_header_is_a_line_and_a_link(path: Path) -> None:
    first, second = path.read_text(encoding="utf-8").splitlines()[:2]
    assert first.startswith("# ") and "docs/" in first, first
    assert not second.startswith("#"), second


def test_extends_takes_a_list_merged_in_order(tmp_path: Path, fake_env_plugin: Path) -> None:
    write(tmp_path, BASE + "teacher:\n  steps: 1\n  batch_size: 8\n", "a.yaml")
    write(tmp_path, "teacher:\n  steps: 2\ndistill:\n  steps: 5\n", "b.yaml")
    top = write(tmp_path, "extends: [a.yaml, b.yaml]\ndistill:\n  steps: 6\n", "top.yaml")
    recipe = load_recipe(top)
    assert (recipe.teacher.steps, recipe.teacher.batch_size, recipe.distill.steps) == (2, 8, 6)
    overlay = write(tmp_path, "teacher:\n  batch_size: 16\n", "overlay.yaml")
    assert load_recipe(top, ["teacher.steps=9"], [overlay]).teacher.model_dump(include={"steps", "batch_size"}) == {
        "steps": 9,
        "batch_size": 16,
    }
    write(tmp_path, "extends: [a.yaml, loop.yaml]\n", "loop.yaml")
    with pytest.raises(RecipeError, match="'extends' forms a cycle"):
        load_recipe(tmp_path / "loop.yaml")
    write(tmp_path, "extends: [a.yaml, 3]\n", "bad.yaml")
    with pytest.raises(RecipeError, match="extends: expected a file path or a list of them"):
        load_recipe(tmp_path / "bad.yaml")
    write(tmp_path, "extends: [a.yaml, gone.yaml]\n", "gone-parent.yaml")
    with pytest.raises(RecipeError, match="extends: file not found"):
        load_recipe(tmp_path / "gone-parent.yaml")


def test_the_field_reference_is_current() -> None:
    """docs/recipe-reference.md is generated from the models; regenerate it with the command in its header."""
    from fodmp_cli.recipe.reference import field_reference

    assert (REPO / "docs" / "recipe-reference.md").read_text(encoding="utf-8") == field_reference()


def test_every_field_of_the_reference_has_a_meaning() -> None:
    from fodmp_cli.recipe.reference import field_reference

    rows = [line for line in field_reference().splitlines() if line.startswith("| `")]
    assert len(rows) > 100
    assert not [row for row in rows if row.rstrip().endswith("|  |")], "fields without a description"
