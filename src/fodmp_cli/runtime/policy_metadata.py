"""The metadata of a policy file as a pydantic model: what every reader of a policy file (eval, serve, export,
inspect, distillation) may rely on once :func:`fodmp_cli.runtime.policy_file.read_policy_metadata` returned it.

It checks the keys the readers use, their types and ranges, and that the blocks agree with each other (the model's
horizon and time grid are the file's); it keeps every other key (readers ignore what they do not know), so a file
stays readable as it grows. What the tensors must hold for this metadata is checked beside them
(:func:`fodmp_cli.runtime.policy_file.check_policy_tensors`).
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class _Block(BaseModel):
    # Unknown keys are kept (a newer writer's additions); numbers must be finite; "0.1" is not a number here.
    model_config = ConfigDict(extra="allow", allow_inf_nan=False, strict=True)


class EnvBlock(_Block):
    name: str = Field(min_length=1)
    config: dict[str, Any]
    gym_id: str | None = None


class ActionMappingBlock(_Block):
    trajectory: str
    trajectory_dim: int = Field(ge=1)
    command: str
    initial_state: Literal["commanded", "measured"]


class HorizonBlock(_Block):
    obs: int = Field(ge=1)
    pred: int = Field(ge=1)
    act: int = Field(ge=1)

    @model_validator(mode="after")
    def _act_within_pred(self) -> HorizonBlock:
        if self.act > self.pred:
            raise ValueError(f"act ({self.act}) must not exceed pred ({self.pred})")
        return self


class DecoderBlock(_Block):
    name: str = Field(min_length=1)
    config: dict[str, Any]


class GridBlock(_Block):
    dt: float = Field(gt=0)
    steps: int = Field(ge=1)


class NetworkBlock(_Block):
    kind: Literal["mlp", "transformer"]
    width: int = Field(ge=1)
    depth: int = Field(ge=1)
    heads: int = Field(1, ge=1)
    ff_mult: int = Field(1, ge=1)
    sigma_embedding: int = Field(ge=2)
    dropout: float = Field(0.0, ge=0.0, lt=1.0)


class PrecondBlock(_Block):
    kind: Literal["mpd", "edm"]
    sigma_data: float = Field(gt=0)


class StudentBlock(_Block):
    variant: Literal["paper", "trajectory"]
    parametrization: Literal["teacher_init", "song"]
    sigma_min: float = Field(gt=0)
    sigma_max: float = Field(gt=0)
    sigma_data: float = Field(gt=0)
    carries_teacher: bool = False
    top_noise_projection: bool = False
    teacher_network: NetworkBlock | None = None


class ModelBlock(_Block):
    decoder: DecoderBlock
    grid: GridBlock
    dof: int = Field(ge=1)
    obs_steps: int = Field(ge=1)
    obs_dim: int = Field(ge=1)
    network: NetworkBlock
    precond: PrecondBlock
    student: StudentBlock | None = None


class PolicyMetadata(_Block):
    format_version: int
    kind: Literal["teacher", "student"]
    method: str = Field(min_length=1)
    env: EnvBlock
    control_dt: float = Field(gt=0)
    obs_key: str | None = None
    action_mapping: ActionMappingBlock
    horizon: HorizonBlock
    model: ModelBlock
    sampler: dict[str, Any]
    tensors_sha256: str | None = Field(None, pattern=r"^[0-9a-f]{64}$")

    @model_validator(mode="after")
    def _blocks_agree(self) -> PolicyMetadata:
        model = self.model
        if (self.horizon.obs, self.horizon.pred) != (model.obs_steps, model.grid.steps):
            raise ValueError(
                f"horizon (obs {self.horizon.obs}, pred {self.horizon.pred}) differs from model.obs_steps "
                f"{model.obs_steps} / model.grid.steps {model.grid.steps}"
            )
        if not math.isclose(self.control_dt, model.grid.dt, rel_tol=1e-9):
            raise ValueError(f"control_dt {self.control_dt} differs from model.grid.dt {model.grid.dt}")
        if self.action_mapping.trajectory_dim != model.dof:
            raise ValueError(
                f"model.dof {model.dof} differs from action_mapping.trajectory_dim {self.action_mapping.trajectory_dim}"
            )
        if self.kind == "student" and model.student is None:
            raise ValueError("a student's model block needs model.student")
        return self


class _SamplerBlock(_Block):
    sigma_min: float = Field(gt=0)
    sigma_max: float = Field(gt=0)

    @model_validator(mode="after")
    def _levels_in_order(self) -> _SamplerBlock:
        if self.sigma_min >= self.sigma_max:
            raise ValueError(f"sigma_min ({self.sigma_min}) must be below sigma_max ({self.sigma_max})")
        return self


class TeacherSampler(_SamplerBlock):
    solver: Literal["euler", "heun"]
    steps: int = Field(ge=1)


class StudentSampler(_SamplerBlock):
    steps: int = Field(ge=1, le=3)
    grid_size: int = Field(ge=2)
    rho: float = Field(7.0, gt=0)
    noise: Literal["trajectory", "standard_normal", "teacher_estimate"]


#: the sampler block of each kind of policy (``sampler``'s keys depend on ``kind``)
SAMPLERS: dict[str, type[_SamplerBlock]] = {"teacher": TeacherSampler, "student": StudentSampler}
