"""How close one-step students come to their teacher, on the recipe's validation windows (normalized units, RMS).

    python benchmarks/consistency.py recipes/pusht.yaml runs/pusht/teacher runs/pusht/student [more students]

For the teacher it reports how much its own plans vary with the noise they start from, how well its ODE has
converged at the recipe's step count, and how much of that variation is decided by the noise's component in the
decoder's range (the part a ``paper_top_input: noise_projection`` student reads). For each student:

* ``vs_teacher``: distance of its one-step plan to a teacher plan (independent noise);
* ``spread``: distance between two of its plans for the same observations (different noise);
* ``matched`` (noise_projection students only): distance to the teacher's plan from the very noise the student's
  parameter noise stands for; at or above ``vs_teacher`` the student has not learned the teacher's noise-to-plan
  map, only its typical plan.

``--split train`` compares on the windows the student was distilled on instead: a student that matches its
teacher there but not on held-out windows has learned the map only where it was shown it.

Writes JSON (``--out``); numbers, not timings, so the machine's load does not matter.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from fodmp_cli.models.diffusion import sampler_sigmas
from fodmp_cli.models.student import decoder_noise_basis
from fodmp_cli.recipe import load_recipe
from fodmp_cli.runtime.policy import Policy
from fodmp_cli.runtime.policy_file import resolve_policy_path
from fodmp_cli.train.data import load_training_data
from fodmp_cli.train.distill_task import projected_parameter_noise


def rms(a: torch.Tensor, b: torch.Tensor) -> float:
    return float(((a - b) ** 2).mean().sqrt())


class Windows:
    """A fixed sample of the recipe's validation (or training) windows in the teacher's normalized space."""

    def __init__(self, recipe_path: Path, teacher: Policy, count: int, split: str = "val") -> None:
        recipe = load_recipe(recipe_path)
        data = load_training_data(recipe, recipe.path(recipe.data.path), normalizer=teacher.normalizer)
        windows = data.val if split == "val" else data.train
        if windows is None:
            raise SystemExit(f"{recipe_path}: the recipe keeps no validation episodes (data.val_fraction)")
        batch = windows.select(torch.randperm(len(windows), generator=torch.Generator().manual_seed(0))[:count])
        self.obs, self.y0, self.dy0, self.traj = batch["obs"], batch["y0"], batch["dy0"], batch["traj"]


def teacher_plan(teacher: Policy, w: Windows, noise: torch.Tensor, steps: int) -> torch.Tensor:
    """The teacher's plan from the given unit trajectory noise (its own sampler, ``steps`` levels)."""
    model, s = teacher.model, teacher.sampler
    sigmas = sampler_sigmas(s, steps)
    with torch.inference_mode():
        params = model.sample(w.obs, w.y0, w.dy0, sigmas, s["solver"], noise=noise)
        return model.decode(params, w.y0, w.dy0)[0]


def student_plan(student: Policy, w: Windows, seed: int) -> torch.Tensor:
    model = student.model
    with torch.inference_mode():
        params = model.plan_params(w.obs, w.y0, w.dy0, student.sampler, torch.Generator().manual_seed(seed))
        return model.decode(params, w.y0, w.dy0)[0]


def matched_plan(student: Policy, w: Windows, noise: torch.Tensor) -> torch.Tensor:
    """A noise_projection student's plan from the parameter noise that stands for trajectory noise ``noise``."""
    model = student.model
    with torch.inference_mode():
        theta = projected_parameter_noise(
            noise, model.top_noise_basis, model.decoder.num_params, torch.Generator().manual_seed(0)
        )
        return model.decode(model(theta, w.obs, w.y0, w.dy0, float(model.sigma_max)), w.y0, w.dy0)[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("recipe", type=Path)
    parser.add_argument("teacher", type=Path)
    parser.add_argument("students", type=Path, nargs="*")
    parser.add_argument("--windows", type=int, default=512, help="windows to compare on")
    parser.add_argument(
        "--split",
        choices=["val", "train"],
        default="val",
        help="held-out validation windows (default) or the windows the student was distilled on",
    )
    parser.add_argument("--out", type=Path, help="default: benchmarks/results/consistency[-train].json")
    args = parser.parse_args()
    if args.out is None:
        args.out = Path(f"benchmarks/results/consistency{'-train' if args.split == 'train' else ''}.json")
    torch.set_num_threads(1)

    teacher = Policy.from_file(resolve_policy_path(args.teacher))
    steps = int(teacher.sampler["steps"])
    w = Windows(args.recipe, teacher, args.windows, args.split)
    gen = torch.Generator().manual_seed(1)
    z1, z2 = (torch.randn(w.traj.shape, generator=gen) for _ in range(2))
    basis = decoder_noise_basis(teacher.model.decoder)
    flat = z2.reshape(len(z2), -1)
    in_range_of_z1 = (z1.reshape(len(z1), -1) @ basis) @ basis.T
    z_mixed = (in_range_of_z1 + flat - (flat @ basis) @ basis.T).view_as(z1)  # z1's in-range part, z2's remainder
    plan1, plan2 = teacher_plan(teacher, w, z1, steps), teacher_plan(teacher, w, z2, steps)
    report = {
        "recipe": str(args.recipe),
        "windows": len(w.obs),
        "split": args.split,
        "teacher": {
            "path": str(args.teacher),
            "steps": steps,
            "noise_to_noise": rms(plan1, plan2),
            "same_in_range_noise": rms(plan1, teacher_plan(teacher, w, z_mixed, steps)),
            "vs_35_steps": rms(plan1, teacher_plan(teacher, w, z1, 35)),
            "one_step_vs_teacher": rms(teacher_plan(teacher, w, z1, 1), plan2),
            "vs_data": rms(plan1, w.traj),
        },
        "students": {},
    }
    for path in args.students:
        student = Policy.from_file(resolve_policy_path(path))
        first = student_plan(student, w, 1)
        row = {
            "vs_teacher": rms(first, plan2),
            "spread": rms(first, student_plan(student, w, 2)),
            "vs_data": rms(first, w.traj),
        }
        if getattr(student.model, "top_noise_basis", None) is not None:
            row["matched"] = rms(matched_plan(student, w, z1), plan1)
        report["students"][str(path)] = row
    print(json.dumps(report, indent=2))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
