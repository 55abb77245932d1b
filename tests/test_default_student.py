"""The default student (issue 32): what a recipe that says nothing about distillation gets, and that the stage keys
see the change, so a run of an unchanged older recipe re-distils instead of mixing old and new."""

from __future__ import annotations

from conftest import REPO
from fodmp_cli.recipe import load_recipe
from fodmp_cli.recipe.sections import DEFAULT_ENDPOINT_OBS_NOISE, DEFAULT_NARROW_STUDENT_LR, DEFAULT_STUDENT_WIDTH
from fodmp_cli.stages.stamps import stage_keys

REACH = REPO / "recipes" / "metaworld-reach.yaml"
#: the distill fields' meaning before the default student: the teacher's network and weights, Algorithm 1 alone
OLD_DEFAULTS = ["distill.network=null", "distill.endpoint_weight=0", "distill.endpoint_rollouts=null"]


def test_a_wide_teachers_student_is_narrowed_started_from_its_shape_and_taught_at_closed_loop_states() -> None:
    recipe = load_recipe(REACH)
    distill, teacher = recipe.distill, recipe.teacher
    assert teacher.network.width == 512 and distill.network is not None
    assert distill.network.width == DEFAULT_STUDENT_WIDTH and distill.network.depth == teacher.network.depth
    assert distill.network.kind == teacher.network.kind and distill.network.dropout == 0.0
    assert distill.optim.lr == DEFAULT_NARROW_STUDENT_LR  # the teacher's rate: a narrow student underfits at 3e-4
    assert distill.init_teacher is not None and distill.init_teacher.run_dir == "runs/{name}/teacher-init"
    assert distill.init_path == "runs/{name}/teacher-init"
    assert distill.endpoint_weight == 1.0 and distill.endpoint_obs_noise == DEFAULT_ENDPOINT_OBS_NOISE
    assert distill.endpoint_obs_noise_scale == "motion"  # a goal that stays put within an episode is not jittered
    assert distill.endpoint_rollouts is not None and distill.endpoint_rollouts.run_dir == "runs/{name}/teacher-rollouts"
    assert distill.endpoint_rollouts.episodes == 60


def test_what_a_recipe_says_is_kept() -> None:
    narrow = load_recipe(REPO / "recipes" / "metaworld-reach-small.yaml")  # a 256-wide teacher: its own network
    assert narrow.distill.network is None and narrow.distill.init_teacher is None
    assert narrow.distill.optim.lr == 3e-4  # the teacher's own weights: distillation's rate
    slow = load_recipe(REACH, ["distill.optim.lr=5e-4"])
    assert slow.distill.optim.lr == 5e-4 and slow.distill.network.width == DEFAULT_STUDENT_WIDTH
    warm = load_recipe(REACH, ["distill.optim.warmup_steps=50"])  # another optim field keeps the default rate
    assert warm.distill.optim.lr == DEFAULT_NARROW_STUDENT_LR and warm.distill.optim.warmup_steps == 50
    kept = load_recipe(REACH, ["distill.network=null"])  # null: the teacher's network and weights
    assert kept.distill.network is None and kept.distill.init_teacher is None
    plain = load_recipe(REACH, ["distill.endpoint_weight=0"])
    assert plain.distill.endpoint_rollouts is None and plain.distill.endpoint_obs_noise == 0.0
    uniform = load_recipe(REACH, ["distill.endpoint_obs_noise=0.1"])  # a number alone keeps its old meaning
    assert uniform.distill.endpoint_obs_noise == 0.1 and uniform.distill.endpoint_obs_noise_scale == "uniform"
    still = load_recipe(REACH, ["distill.endpoint_obs_noise=0"])
    assert still.distill.endpoint_obs_noise == 0.0 and still.distill.endpoint_obs_noise_scale == "uniform"
    scaled = load_recipe(REACH, ["distill.endpoint_obs_noise_scale=motion"])
    assert scaled.distill.endpoint_obs_noise == DEFAULT_ENDPOINT_OBS_NOISE
    mine = load_recipe(REACH, ["distill.init_from=runs/x/teacher-w384"])
    assert mine.distill.init_teacher is None and mine.distill.init_path == "runs/x/teacher-w384"
    fresh = load_recipe(REACH, ["distill.init_teacher=null"])
    assert fresh.distill.network.width == DEFAULT_STUDENT_WIDTH and fresh.distill.init_path is None
    ablation = load_recipe(REACH, ["distill.experimental.paper_top_input=teacher_estimate"])
    assert ablation.distill.endpoint_weight == 0.0 and ablation.distill.endpoint_rollouts is None


def test_the_baselines_student_is_the_teachers_own_network_without_the_endpoint_term() -> None:
    dp = load_recipe(REACH, overlays=[REPO / "recipes" / "overlays" / "dp.yaml"])
    assert dp.decoder.name == "chunk" and dp.distill.network is None and dp.distill.init_teacher is None
    assert dp.distill.endpoint_weight == 0.0 and dp.distill.endpoint_rollouts is None
    assert dp.distill.endpoint_obs_noise == 0.0


def test_the_default_term_survives_the_fields_a_recipe_sets_beside_it() -> None:
    pusht = REPO / "recipes" / "pusht.yaml"
    tuned = load_recipe(pusht, ["distill.init_teacher.dropout=0.1"]).distill  # init_teacher set, network not
    assert tuned.network.width == DEFAULT_STUDENT_WIDTH and tuned.init_teacher.dropout == 0.1
    assert tuned.endpoint_weight == 1.0 and tuned.endpoint_rollouts is not None
    # benchmarks/methods.py places each decoder's stages beside its own teacher
    placed = ["teacher.run_dir=runs/{name}/mpd", "distill.endpoint_rollouts.run_dir=runs/{name}/mpd-rollouts"]
    moved = load_recipe(pusht, [*placed, "distill.init_teacher.run_dir=runs/{name}/mpd-init"]).distill
    assert moved.endpoint_weight == 1.0 and moved.endpoint_obs_noise == DEFAULT_ENDPOINT_OBS_NOISE
    assert moved.init_teacher.run_dir == "runs/{name}/mpd-init" and moved.network.width == DEFAULT_STUDENT_WIDTH
    slash = load_recipe(pusht, ["teacher.run_dir=runs/x/teacher/"]).distill  # not inside the teacher's directory
    assert slash.init_teacher.run_dir == "runs/x/teacher-init"
    assert slash.endpoint_rollouts.run_dir == "runs/x/teacher-rollouts"
    own = load_recipe(pusht, ["distill.init_from=runs/x/teacher"]).distill  # a starting point of the teacher's shape
    assert own.network is None and own.init_teacher is None and own.optim.lr == 3e-4


def test_the_student_trains_as_long_as_its_teacher_unless_the_recipe_says() -> None:
    pusht = REPO / "recipes" / "pusht.yaml"
    assert load_recipe(pusht).distill.steps == load_recipe(pusht).teacher.steps == 15000
    assert load_recipe(pusht, ["teacher.steps=700"]).distill.steps == 700
    assert load_recipe(pusht, ["distill.steps=900"]).distill.steps == 900
    assert load_recipe(REACH).distill.steps == 3000  # the MetaWorld suite's own budget (recipes/base/metaworld.yaml)
    old = stage_keys(load_recipe(pusht, ["distill.steps=9000"]))  # Push-T's distill.steps before the default
    assert stage_keys(load_recipe(pusht))["distill"] != old["distill"]


def test_a_suites_stages_lie_beside_each_tasks_teacher() -> None:
    suite = load_recipe(REPO / "recipes" / "metaworld-medium.yaml")
    assert suite.distill.init_teacher.run_dir == "runs/{name}/{task}/teacher-init"
    assert suite.distill.endpoint_rollouts.run_dir == "runs/{name}/{task}/teacher-rollouts"


def test_an_unchanged_older_recipe_re_distils_and_keeps_its_data_and_teacher() -> None:
    new, old = stage_keys(load_recipe(REACH)), stage_keys(load_recipe(REACH, OLD_DEFAULTS))
    assert new["collect"] == old["collect"] and new["train-teacher"] == old["train-teacher"]
    assert new["distill"] != old["distill"]
