"""The paper's Table I on this machine: DP, ManiCM-style, MPD and FODMP side by side, same data, same seeds.

For each recipe: one dataset (collect), then for each decoder (chunk -> DP/ManiCM, prodmp -> MPD/FODMP) a teacher
and its distilled student, each evaluated on the same held-out seeds, and the teacher at one sampler step (its
one-step denoiser: the ablation that shows what distillation adds). Writes JSON and a markdown table.

    python benchmarks/methods.py --recipes recipes/metaworld-push.yaml recipes/metaworld-reach.yaml \
        --episodes 50 --out benchmarks/results/methods.json

Stages that are already complete (same recipe sections) are reused, so an interrupted benchmark resumes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from fodmp_cli.errors import UserError
from fodmp_cli.recipe import load_recipe
from fodmp_cli.runtime.policy import resolve_act_steps
from fodmp_cli.stages.collect import collect
from fodmp_cli.stages.distill import distill
from fodmp_cli.stages.evaluate import evaluate
from fodmp_cli.stages.runner import run_stage
from fodmp_cli.stages.stamps import stage_keys
from fodmp_cli.stages.student_inputs import record_rollouts_stage, train_init_teacher_stage
from fodmp_cli.stages.teacher import train_teacher
from table import markdown
from table import row as report_row

DECODERS = {"chunk": ("dp", "manicm"), "prodmp": ("mpd", "fodmp")}
#: what DP and ManiCM-style are trained with where no --dp-recipes entry says otherwise
DP_OVERLAY = Path(__file__).resolve().parents[1] / "recipes" / "overlays" / "dp.yaml"


def one_recipe(path: str, args: argparse.Namespace, dp_path: str | None = None) -> list[dict]:
    """The four methods on ``path``'s task; DP and ManiCM-style from ``dp_path`` where given (a recipe of its own,
    e.g. without the ProDMP recipe's dropout), else from ``path`` with ``recipes/overlays/dp.yaml``."""
    rows = []
    base = load_recipe(path, args.set or [])
    data_path = base.path(base.data.path)
    run_stage(
        "collect",
        data_path,
        stage_keys(base)["collect"],
        args.quiet,
        lambda resume: collect(base, resume=resume, quiet=args.quiet),
        adopt_unstamped=True,
    )
    for decoder, (teacher_name, student_name) in DECODERS.items():
        overrides = [
            *(args.set or []),
            f"decoder.name={decoder}",
            f"teacher.run_dir=runs/{{name}}/{teacher_name}",
            f"distill.run_dir=runs/{{name}}/{student_name}",
        ]
        source = dp_path if decoder == "chunk" and dp_path else path
        overlays = [DP_OVERLAY] if decoder == "chunk" and not dp_path else []
        recipe = load_recipe(source, overrides, overlays)
        # Each teacher's own rollouts and each student's own starting point (of its decoder), beside its teacher.
        beside = []
        if recipe.distill.endpoint_rollouts is not None:
            beside.append(f"distill.endpoint_rollouts.run_dir=runs/{{name}}/{teacher_name}-rollouts")
        if recipe.distill.init_teacher is not None:
            beside.append(f"distill.init_teacher.run_dir=runs/{{name}}/{teacher_name}-init")
        if beside:  # loaded again, not set above: setting a field the recipe leaves unset would switch it on
            recipe = load_recipe(source, [*overrides, *beside], overlays)
        keys = stage_keys(recipe)
        teacher_dir, student_dir = recipe.path(recipe.teacher.run_dir), recipe.path(recipe.distill.run_dir)
        t0 = time.time()
        run_stage(
            "train-teacher",
            teacher_dir,
            keys["train-teacher"],
            args.quiet,
            lambda resume, r=recipe: train_teacher(r, resume=resume, quiet=args.quiet),
        )
        t1 = time.time()  # the student's own stages from here: its starting point, the rollouts, distill
        if recipe.distill.init_teacher is not None:
            train_init_teacher_stage(recipe, "auto", args.quiet)
        if recipe.distill.endpoint_rollouts is not None:
            record_rollouts_stage(recipe, teacher_dir, keys["train-teacher"], args.quiet)
        keys = stage_keys(recipe)  # distill's key digests the recorded file and the starting point, made only now
        run_stage(
            "distill",
            student_dir,
            keys["distill"],
            args.quiet,
            lambda resume, r=recipe: distill(r, resume=resume, quiet=args.quiet),
        )
        t2 = time.time()
        evaluations = [("teacher", teacher_dir, t1 - t0, None), ("student", student_dir, t2 - t1, None)]
        if args.one_step_teacher:
            evaluations.insert(1, ("teacher@1", teacher_dir, 0.0, 1))
        for label, run_dir, seconds, sampler_steps in evaluations:
            # Each recipe's horizon.act, whatever act a reused policy was trained under (training never reads it).
            report = evaluate(
                run_dir,
                episodes=args.episodes,
                seed=recipe.eval.seed,
                workers=args.workers,
                max_steps=recipe.eval.max_steps,
                quiet=args.quiet,
                sampler_steps=sampler_steps,
                act_steps=args.act_steps,
                recipe_act=recipe.horizon.act,
            )  # writes run_dir/eval.json (or eval-steps1.json, eval-act{A}.json), which table.row() reads
            rows.append(
                {
                    **report_row(Path(report["written_to"])),
                    "recipe": recipe.name,
                    "role": label,
                    "train_seconds_this_call": seconds,
                }
            )
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    return rows


def _data_of(path: str, args: argparse.Namespace, overlays: list[Path] | None = None) -> dict:
    """What every method of a comparison must share: the task, its dataset, the horizon and the eval seeds
    (``data.workers`` and ``eval.workers`` only say how many processes did the work)."""
    resolved = load_recipe(path, args.set or [], overlays or []).resolved()
    shared = {k: resolved[k] for k in ("name", "seed", "env", "horizon")}
    shared["data"] = {k: v for k, v in resolved["data"].items() if k != "workers"}
    shared["eval"] = {k: v for k, v in resolved["eval"].items() if k != "workers"}
    return shared


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--recipes", nargs="+", required=True)
    parser.add_argument(
        "--dp-recipes",
        nargs="+",
        help="one per --recipes entry, in order: the recipe DP and ManiCM-style are trained from (its own teacher "
        "section, e.g. recipes/pusht-dp.yaml); default: each --recipes entry with recipes/overlays/dp.yaml",
    )
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--set", action="append", help="recipe override applied to every recipe")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/methods.json"))
    parser.add_argument(
        "--one-step-teacher",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also evaluate each teacher at one sampler step: what distillation has to beat",
    )
    parser.add_argument(
        "--act-steps",
        type=int,
        default=None,
        help="evaluate every method executing this many steps of each plan (default: each recipe's horizon.act)",
    )
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args()
    dp_recipes = args.dp_recipes or [None] * len(args.recipes)
    if len(dp_recipes) != len(args.recipes):
        parser.error(f"--dp-recipes names {len(dp_recipes)} recipes for {len(args.recipes)} --recipes")
    for path, dp_path in zip(args.recipes, dp_recipes, strict=True):
        if dp_path is None:
            continue
        try:
            theirs, ours = _data_of(dp_path, args), _data_of(path, args)
        except UserError as exc:
            parser.error(str(exc))
        differing = [k for k in theirs if theirs[k] != ours[k]]
        if differing:
            parser.error(f"{dp_path}: its {', '.join(differing)} differ from {path}'s; the methods must share them")
    if args.act_steps is not None:  # refused before any stage runs, not after the training it would waste
        for path in args.recipes:
            try:
                resolve_act_steps(load_recipe(path, args.set or []).horizon.model_dump(), args.act_steps)
            except UserError as exc:
                parser.error(f"{path}: {exc}")
    started = time.time()
    rows = [row for path, dp in zip(args.recipes, dp_recipes, strict=True) for row in one_recipe(path, args, dp)]
    result = {
        "rows": rows,
        "seconds": time.time() - started,
        "overrides": args.set or [],
        "act_steps": args.act_steps,
        "dp_recipes": args.dp_recipes,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    args.out.with_suffix(".md").write_text(markdown(rows) + "\n")
    print(json.dumps(result, indent=2))
    print(markdown(rows), file=sys.stderr)


if __name__ == "__main__":
    main()
