"""Stage stamps and cache keys: which recipe sections each stage depends on, and whether its output is current."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from fodmp_cli.artifacts import atomic_write_json, file_sha256
from fodmp_cli.errors import UserError
from fodmp_cli.recipe import Recipe
from fodmp_cli.runtime.policy_file import resolve_policy_path

STAMP = "fodmp-stage.json"
#: the layout of a stamp and the keys in it; a stamp without one is of schema 1, whose keys are computed the same way
STAMP_SCHEMA = 2


#: recipe sections (or dotted fields) each stage depends on, besides the stages before it; data.workers is
#: absent on purpose: the dataset does not depend on how many processes collected it, and horizon.act because
#: training never reads it (how many steps of each plan run before a replan is the evals' choice)
STAGE_SECTIONS: dict[str, list[str]] = {
    "collect": ["seed", "env", "data.path", "data.episodes", "data.keep_failures"],
    "train-teacher": ["data.val_fraction", "decoder", "horizon.obs", "horizon.pred", "teacher"],
    "distill": ["distill"],
}


#: an eval depends on the policy it scores (teacher or student), the eval section and the execution horizon
EVAL_SECTIONS = ["eval", "horizon.act"]


def eval_digest(recipe: Recipe) -> str:
    """The eval sections' digest. In lockstep no lead applies, so ``eval.lead_state`` changes nothing there and is
    left out: lockstep evals keep the keys they had before the field existed instead of re-running."""
    resolved = recipe.resolved()
    if str(resolved["eval"]["latency"]) == "0":
        resolved = json.loads(json.dumps(resolved))
        resolved["eval"].pop("lead_state", None)
    return recipe.section_digest(EVAL_SECTIONS, resolved)


def _input_files_digest(recipe: Recipe, stage: str) -> str:
    """Files a stage reads besides the recipe and earlier stages: distill's recorded plan inputs and initialising
    teacher, by content, so re-making them at the same path re-runs distill (a missing file leaves the key alone;
    distill refuses it)."""

    if stage != "distill":
        return ""
    digests = []
    for name in (recipe.distill.endpoint_observations_file, recipe.distill.init_path):
        try:  # a file, or a run directory's policy file, as distill reads it
            digests.append(file_sha256(resolve_policy_path(recipe.path(name))) if name else "")
        except UserError:
            digests.append("")
    return "".join(digests)


def stage_keys(recipe: Recipe) -> dict[str, str]:
    files = {stage: _input_files_digest(recipe, stage) for stage in STAGE_SECTIONS}
    return _chained_keys(recipe, STAGE_SECTIONS, recipe.resolved(), files)


#: dotted fields no output depends on (how many processes did the work), left out of every key
_NOT_IN_KEYS = ("distill.endpoint_rollouts.workers",)
#: fields added after runs were stamped, left out of the keys while at their default (which is what those runs did),
#: so the runs stay current
_NEWER_FIELDS_AT_DEFAULT = {"distill.endpoint_obs_noise_scale": "uniform"}


def _key_view(resolved: dict[str, Any]) -> dict[str, Any]:
    """The resolved recipe as the stage keys read it: without the fields of :data:`_NOT_IN_KEYS`, nor those of
    :data:`_NEWER_FIELDS_AT_DEFAULT` where they hold their default."""
    view = json.loads(json.dumps(resolved))

    def parent_of(dotted: str) -> tuple[Any, str]:
        *parents, last = dotted.split(".")
        node: Any = view
        for part in parents:
            node = node.get(part) if isinstance(node, dict) else None
        return (node if isinstance(node, dict) else {}), last

    for dotted in _NOT_IN_KEYS:
        node, last = parent_of(dotted)
        node.pop(last, None)
    for dotted, default in _NEWER_FIELDS_AT_DEFAULT.items():
        node, last = parent_of(dotted)
        if node.get(last) == default:
            node.pop(last)
    return view


def _chained_keys(
    recipe: Recipe, sections_of: dict[str, list[str]], resolved: dict[str, Any], files: dict[str, str]
) -> dict[str, str]:
    keys, previous = {}, ""
    resolved = _key_view(resolved)
    for stage, sections in sections_of.items():
        digest = recipe.section_digest(sections, resolved) + files[stage]
        previous = hashlib.sha256((previous + digest).encode()).hexdigest()
        keys[stage] = previous
    return keys


def _stamp_path(output: Path) -> Path:
    # A zarr store is a directory too; the stamp sits beside it so it never touches the store's layout.
    return output.with_name(output.name + "." + STAMP) if output.suffix == ".zarr" else output / STAMP


def read_stamp(output: Path) -> dict[str, Any] | None:
    """The stamp beside ``output``, or None where there is none (or it cannot be read: the stage re-runs)."""
    path = _stamp_path(output)
    try:
        stamp = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if not isinstance(stamp, dict):
        return None
    schema = stamp.get("schema", 1)
    if not isinstance(schema, int) or schema > STAMP_SCHEMA:
        raise UserError(
            f"{path}: stage stamp schema {schema!r} is newer than this fodmp's ({STAMP_SCHEMA}); upgrade fodmp, or "
            "remove the stamp to have the stage re-run"
        )
    return stamp


def _write_stamp(output: Path, key: str, complete: bool, result: dict[str, Any] | None = None) -> None:
    path = _stamp_path(output)
    atomic_write_json(path, {"schema": STAMP_SCHEMA, "key": key, "complete": complete, "result": result})


def _init_teacher_key(init_recipe: Recipe) -> str:
    # The starting point's recipe is a recipe of its own (no starting point, no rollouts): its train-teacher key.
    keys = _chained_keys(init_recipe, STAGE_SECTIONS, init_recipe.resolved(), dict.fromkeys(STAGE_SECTIONS, ""))
    return keys["train-teacher"]


def init_teacher_staleness(recipe: Recipe) -> str | None:
    """Why ``distill.init_teacher``'s run directory is not this recipe's starting point, as its stage stamp tells, or
    None: its training did not finish, or it was trained for other settings (the key reads the recipe's text, so
    another spelling of the same ``run_dir`` reads as other settings too). A directory without a stamp was made
    outside ``fodmp run`` and is taken as it is, as ``distill.init_from`` is (``fodmp distill``)."""
    init_recipe = recipe.init_teacher_recipe()
    run_dir = init_recipe.path(init_recipe.teacher.run_dir)
    stamp = read_stamp(run_dir)
    if stamp is None:
        return None
    if not stamp.get("complete"):
        return f"its training did not finish, its stage stamp says ({_stamp_path(run_dir)})"
    if stamp.get("key") != _init_teacher_key(init_recipe):
        return f"its stage stamp says it was trained for other settings ({_stamp_path(run_dir)})"
    return None
