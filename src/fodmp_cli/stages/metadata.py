"""The metadata a policy file carries so that it plans with no recipe and no run directory."""

from __future__ import annotations

from typing import Any

from fodmp_cli.api import EnvSpec
from fodmp_cli.recipe import DistillSection, Recipe


def method_name(kind: str, decoder: str) -> str:
    """The paper's names for the four trainer x decoder combinations."""
    if kind == "teacher":
        return "dp" if decoder == "chunk" else "mpd" if decoder == "prodmp" else f"mpd-{decoder}"
    return "manicm" if decoder == "chunk" else "fodmp" if decoder == "prodmp" else f"fodmp-{decoder}"


def teacher_model_meta(recipe: Recipe, spec: EnvSpec, obs_dim: int) -> dict[str, Any]:
    net = recipe.teacher.network.model_dump()
    return {
        "decoder": {"name": recipe.decoder.name, "config": recipe.decoder_config.model_dump(mode="json")},
        "grid": {"dt": spec.control_dt, "steps": recipe.horizon.pred},
        "dof": spec.action_mapping.trajectory_dim,
        "obs_steps": recipe.horizon.obs,
        "obs_dim": obs_dim,
        "network": net,
        "precond": {
            "kind": "edm" if recipe.decoder.name == "chunk" else "mpd",
            "sigma_data": recipe.teacher.sigma_data,
        },
    }


def policy_meta(
    recipe: Recipe, spec: EnvSpec, kind: str, model_meta: dict[str, Any], sampler: dict[str, Any], extra: dict[str, Any]
) -> dict[str, Any]:
    """Metadata that lets a policy file plan with no recipe and no run directory."""
    mapping = spec.action_mapping
    return {
        "kind": kind,
        "method": method_name(kind, recipe.decoder.name),
        "recipe_name": recipe.name,
        "env": {"name": recipe.env.name, "config": recipe.env_config.model_dump(mode="json"), "gym_id": spec.gym_id},
        "control_dt": spec.control_dt,
        "obs_key": spec.obs_key,
        "action_mapping": {
            "trajectory": mapping.trajectory,
            "trajectory_dim": mapping.trajectory_dim,
            "command": mapping.command,
            "initial_state": mapping.initial_state,
        },
        "horizon": recipe.horizon.model_dump(),
        "model": model_meta,
        "sampler": sampler,
        **extra,
    }


def student_model_meta(teacher_model: dict[str, Any], cfg: DistillSection, sigma_data: float) -> dict[str, Any]:
    """The teacher's model block with the student's settings; ``network`` is the student's own where
    ``distill.network`` names one, and ``student.teacher_network`` the teacher's (for a carried teacher)."""
    return {
        **teacher_model,
        "network": cfg.network.model_dump() if cfg.network is not None else teacher_model["network"],
        "student": {
            "teacher_network": teacher_model["network"],
            "own_network": cfg.network is not None,
            "variant": cfg.experimental.variant,
            "parametrization": cfg.experimental.parametrization,
            "sigma_min": cfg.sigma_min,
            "sigma_max": cfg.sigma_max,
            "sigma_data": sigma_data,
            "carries_teacher": cfg.experimental.inference_noise == "teacher_estimate",
            "top_noise_projection": cfg.experimental.variant == "paper"
            and cfg.experimental.top_input == "noise_projection",
        },
    }
