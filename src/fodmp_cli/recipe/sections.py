"""Recipes: one typed tree of every setting, loaded from YAML, with readable validation errors.

A recipe file may ``extends: other.yaml`` (resolved relative to the file, deep-merged, the extending file
winning), and the CLI applies dotted overrides (``--set teacher.steps=200``) on top. Plugin sections
(``env:`` and ``decoder:``) are validated by the plugin's own pydantic ``Config`` model, found by the
section's ``name`` through the entry-point registry.

Every path string may contain ``{name}``, replaced by the recipe's name.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, field_validator, model_validator

from fodmp_cli.api import PluginConfig
from fodmp_cli.errors import UserError
from fodmp_cli.latency import LatencyModel

#: the largest seed a recipe takes: env reset seeds are 32-bit (Push-T, like numpy's legacy seeding, refuses larger)
MAX_SEED = 2**32 - 1
#: collect draws up to 5 attempts per episode from 999,983 distinct seeds (``fodmp_cli.data.seeds``)
MAX_COLLECT_EPISODES = 199_996
#: processes a stage may start
MAX_WORKERS = 256
#: episodes of one evaluation (each gets a seed, a rollout and a report row)
MAX_EVAL_EPISODES = 1_000_000


class Section(BaseModel):
    # Every float of a recipe is finite: an inf or NaN learning rate validated, then failed minutes into training.
    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)


def _seeds_fit(name: str, first: int, count: int) -> None:
    if first + count - 1 > MAX_SEED:
        raise ValueError(f"{name} seeds {first}..{first + count - 1} pass {MAX_SEED} (seeds are 32-bit)")


#: the default student's widest network (docs/results.md, "One distillation default"): at batch 1 a plan is mostly
#: the time to stream the student's weights from memory, and a 384-wide MLP's (3.4 MB) plans over 10x faster than a
#: 512-wide teacher's ten calls in the eval loop, where the 512-wide student's plans are 4-8x faster
DEFAULT_STUDENT_WIDTH = 384
#: the endpoint term's weight in a recipe that leaves it unset (the default student)
DEFAULT_ENDPOINT_WEIGHT = 1.0
#: the endpoint term's observation jitter in a recipe that leaves it unset, in each dimension's within-episode
#: spread (endpoint_obs_noise_scale motion): about Push-T's tuned 0.1 where every dimension moves, and none on a
#: goal that stays put within an episode, which uniform jitter cost reach
DEFAULT_ENDPOINT_OBS_NOISE = 0.5
#: the default student's learning rate where it is narrower than the teacher: the teacher's 1e-3, not distillation's
#: 3e-4 (at 3e-4 the 384-wide students underfit the teacher's map on their own training windows: Push-T 7-11 points
#: under MPD, within 5 at 1e-3)
DEFAULT_NARROW_STUDENT_LR = 1e-3


# ------------------------------------------------------------------------------------------------
# Sections
# ------------------------------------------------------------------------------------------------


class PluginSection(BaseModel):
    """``env:`` / ``decoder:``: ``name`` picks the plugin; the other keys belong to its Config."""

    model_config = ConfigDict(extra="allow")
    name: str


class DataSection(Section):
    """The demonstrations: where ``fodmp collect`` writes them and how many."""

    path: str = Field("runs/{name}/data.zarr", description="zarr store written by collect, read by training")
    episodes: int = Field(100, ge=1, le=MAX_COLLECT_EPISODES, description="successful episodes to collect")
    workers: int = Field(1, ge=1, le=MAX_WORKERS, description="collect processes")
    keep_failures: bool = Field(False, description="also store episodes where the expert failed")
    val_fraction: float = Field(0.1, ge=0.0, lt=1.0, description="episodes held out for validation loss")


class HorizonSection(Section):
    """How much a plan sees and predicts, and how much of each plan runs before the next."""

    obs: int = Field(2, ge=1, description="observation steps the policy reads (T_obs)")
    pred: int = Field(16, ge=1, description="steps a plan predicts (T_pred)")
    act: int = Field(
        8,
        ge=1,
        description="steps of a plan executed before replanning (T_act); an execution setting that training never "
        "reads, so changing it re-runs only the evals",
    )

    @model_validator(mode="after")
    def _act_within_pred(self) -> HorizonSection:
        if self.act > self.pred:
            raise ValueError(f"act ({self.act}) must not exceed pred ({self.pred})")
        return self


class NetworkSection(Section):
    """The parameter network E (a residual MLP on CPUs, or MPD's transformer)."""

    kind: Literal["mlp", "transformer"] = Field("mlp", description="mlp is the CPU default")
    width: int = Field(512, ge=8, description="hidden width (mlp) or model dimension (transformer)")
    depth: int = Field(3, ge=1, description="residual blocks (mlp) or decoder layers (transformer)")
    heads: int = Field(4, ge=1, description="attention heads (transformer)")
    ff_mult: int = Field(4, ge=1, description="feed-forward width / model width (transformer)")
    dropout: float = Field(0.0, ge=0.0, lt=1.0, description="dropout in the residual blocks while training")
    sigma_embedding: int = Field(64, ge=4, description="sinusoidal noise-level embedding size")

    @model_validator(mode="after")
    def _shape(self) -> NetworkSection:
        if self.kind == "transformer" and self.width % self.heads:
            raise ValueError(f"transformer width {self.width} must be divisible by heads {self.heads}")
        if self.sigma_embedding % 2:
            raise ValueError(f"sigma_embedding must be even, got {self.sigma_embedding}")
        return self


class OptimSection(Section):
    """AdamW with linear warm-up and a cosine schedule."""

    lr: float = Field(1e-3, gt=0, description="AdamW peak learning rate (cosine schedule after warm-up)")
    betas: tuple[Annotated[float, Field(ge=0, lt=1)], Annotated[float, Field(ge=0, lt=1)]] = Field(
        (0.95, 0.999), description="AdamW betas, each in [0, 1)"
    )
    weight_decay: float = Field(1e-3, ge=0, description="AdamW weight decay")
    warmup_steps: int = Field(200, ge=0, description="linear learning-rate warm-up steps")
    grad_clip: float = Field(1.0, gt=0, description="gradient norm clip")


class DistillOptimSection(OptimSection):
    """Distillation's optimizer: a lower default learning rate, kept when a recipe sets only other fields."""

    lr: float = Field(
        3e-4,
        gt=0,
        description="AdamW peak learning rate (cosine schedule after warm-up). Unset where the default student is "
        "narrower than the teacher: 1e-3, the teacher's",
    )


class TeacherSection(Section):
    """The diffusion teacher (MPD with ProDMP, Diffusion Policy with the chunk decoder): training and its sampler."""

    run_dir: str = Field("runs/{name}/teacher", description="where the teacher's checkpoints and policy file go")
    steps: int = Field(4000, ge=1, description="optimizer steps")
    batch_size: int = Field(256, ge=1, description="training windows per optimizer step")
    optim: OptimSection = OptimSection()
    ema_decay: float = Field(0.995, ge=0.0, lt=1.0, description="EMA of the weights, which the policy file holds")
    checkpoint_every: int = Field(500, ge=1, description="steps between checkpoints (and validation losses)")
    network: NetworkSection = NetworkSection()
    sigma_data: float = Field(0.5, gt=0, description="data std of the preconditioning (normalized trajectories)")
    train_sigma_mean: float = Field(-1.2, description="log-normal training noise: mean of log sigma")
    train_sigma_std: float = Field(1.2, gt=0, description="log-normal training noise: std of log sigma")
    sigma_min: float = Field(0.05, gt=0, description="smallest sampler noise level")
    sigma_max: float = Field(5.0, gt=0, description="largest sampler noise level")
    sampler: Literal["euler", "heun"] = Field("euler", description="ODE solver of the teacher's sampler")
    sampler_steps: int = Field(10, ge=1, le=10_000, description="sampler levels per plan (network calls: x2 with heun)")
    obs_noise: float = Field(
        0.0,
        ge=0.0,
        description="std of Gaussian jitter added to each training batch's normalized observations (not to "
        "validation's): the teacher learns to act near the demonstrated states too, which closed-loop control "
        "reaches; 0 (default): the demonstrations' observations as recorded",
    )

    @model_validator(mode="after")
    def _sigma_order(self) -> TeacherSection:
        if self.sigma_min >= self.sigma_max:
            raise ValueError(f"sigma_min ({self.sigma_min}) must be below sigma_max ({self.sigma_max})")
        return self


class RolloutsSection(Section):
    """The teacher's own closed-loop rollouts, recorded by ``fodmp run`` for ``distill.endpoint_rollouts``."""

    run_dir: str = Field("runs/{name}/teacher-rollouts", description="where the recorded rollouts go")
    episodes: int = Field(60, ge=1, le=MAX_EVAL_EPISODES, description="teacher episodes to record")
    seed: int = Field(
        1_200_000,
        ge=0,
        le=MAX_SEED,
        description="first rollout episode seed; must lie apart from the eval's (the rollouts' states become training "
        "data, and eval refuses the student on them)",
    )
    workers: int = Field(1, ge=1, le=MAX_WORKERS, description="processes (no output depends on it)")

    @model_validator(mode="after")
    def _seeds(self) -> RolloutsSection:
        _seeds_fit("distill.endpoint_rollouts", self.seed, self.episodes)
        return self

    def plan_inputs(self) -> str:
        return f"{self.run_dir}/plan-inputs.safetensors"


class InitTeacherSection(Section):
    """The student's starting point, trained by ``fodmp run``: a teacher of ``distill.network``'s shape on the
    recipe's data, with the recipe's teacher section otherwise (``distill.init_from``, made inside the pipeline)."""

    run_dir: str = Field("runs/{name}/teacher-init", description="where the starting point is trained")
    steps: int | None = Field(None, ge=1, description="its optimizer steps; teacher.steps when unset")
    dropout: float | None = Field(
        None,
        ge=0.0,
        lt=1.0,
        description="its network's dropout (a training choice, not part of the student's shape); "
        "teacher.network.dropout when unset",
    )


class ExperimentalDistillSection(Section):
    """Research axes of distillation that lost in measurement (docs/results.md, "Distillation") or that only the
    ablations use. The defaults are fodmp's algorithm; a recipe touches these to reproduce an ablation."""

    variant: Literal["paper", "trajectory"] = Field(
        "paper",
        description="paper (default): Algorithm 1, the student reads the teacher network's parameter estimate; "
        "trajectory: the student reads the noisy trajectory itself (0% on Push-T, 42% on push)",
    )
    paper_inference_noise: Literal["standard_normal", "teacher_estimate"] = Field(
        "standard_normal",
        description="variant paper: one-call inference from theta_T ~ N(0, I) (default), or from the teacher's "
        "parameter estimate of trajectory noise (what Algorithm 1 trains on; two network calls per plan)",
    )
    paper_top_input: Literal["auto", "teacher_estimate", "inference_noise", "noise_projection"] = Field(
        "auto",
        description="variant paper: what the student reads at the top grid level in training. auto (default): what "
        "inference feeds it, noise_projection (theta_T ~ N(0, I) as tau_T's own noise in an orthonormal basis of the "
        "decoder's range) with standard_normal inference, teacher_estimate otherwise; teacher_estimate: Algorithm 1 "
        "to the letter (0% on Push-T); inference_noise: N(0, I) independent of tau_T (averages the teacher's modes)",
    )
    teacher_substeps: int = Field(
        1,
        ge=1,
        description="solver steps the teacher takes across the skip interval (1: Algorithm 1's single step)",
    )
    distance_space: Literal["trajectory", "params"] = Field(
        "trajectory", description="compare student and target after decoding (default) or as raw parameters"
    )
    weighting: Literal["uniform", "inverse_step"] = Field(
        "uniform", description="lambda(t_n): uniform (default, OpenAI CD) or 1/(t_{n+k} - t_n) (improved CT)"
    )
    parametrization: Literal["teacher_init", "song"] = Field(
        "teacher_init",
        description="c_out = 1 - c_skip (default: a student initialised from the teacher starts as its one-step "
        "denoiser) or Song et al.'s c_out = (s - s_min) s_d / sqrt(s^2 + s_d^2)",
    )
    inference_steps: int = Field(
        1,
        ge=1,
        le=3,
        description="consistency steps per plan (1: one network call); more need variant trajectory or "
        "paper_inference_noise teacher_estimate",
    )

    @model_validator(mode="after")
    def _consistent(self) -> ExperimentalDistillSection:
        if self.paper_top_input in ("inference_noise", "noise_projection") and (
            self.paper_inference_noise != "standard_normal"
        ):
            raise ValueError(
                f"paper_top_input: {self.paper_top_input} trains the top level on N(0, I) parameter noise; it needs "
                "paper_inference_noise: standard_normal"
            )
        if self.variant == "paper" and self.paper_inference_noise == "standard_normal" and self.inference_steps > 1:
            raise ValueError("inference_steps > 1 needs variant trajectory or paper_inference_noise teacher_estimate")
        return self

    @property
    def top_input(self) -> str:
        """``paper_top_input`` with ``auto`` resolved: the top level trains on what inference will feed."""
        if self.paper_top_input != "auto":
            return self.paper_top_input
        return "noise_projection" if self.paper_inference_noise == "standard_normal" else "teacher_estimate"

    @property
    def inference_noise(self) -> str:
        """What one-step inference starts from: ``trajectory`` noise, ``standard_normal`` parameter noise or the
        teacher's ``teacher_estimate`` of trajectory noise (the policy file's ``sampler.noise``)."""
        return "trajectory" if self.variant == "trajectory" else self.paper_inference_noise


class DistillSection(Section):
    """Consistency distillation of the teacher into a one-step student (the paper's Algorithm 1), with the
    endpoint term. The fields here are the algorithm fodmp ships; ``experimental`` holds the ablations."""

    run_dir: str = Field("runs/{name}/student", description="where the student's checkpoints and policy file go")
    steps: int = Field(
        8000, ge=1, description="optimizer steps; in a recipe that leaves it unset, as many as teacher.steps"
    )
    batch_size: int = Field(256, ge=1, description="training windows per optimizer step")
    optim: DistillOptimSection = DistillOptimSection()
    ema_decay: float = Field(0.995, ge=0.0, lt=1.0, description="EMA of the student used for evaluation")
    target_ema: float = Field(
        0.95, ge=0.0, lt=1.0, description="mu of the target network phi^- (0.95: OpenAI's ImageNet runs, ManiCM)"
    )
    checkpoint_every: int = Field(500, ge=1, description="steps between checkpoints (and validation losses)")
    grid_size: int = Field(
        10,
        ge=2,
        le=10_000,
        description="N of the Karras grid over [sigma_min, sigma_max]; the levels Algorithm 1 links",
    )
    skip: int = Field(1, ge=1, description="k: grid steps the teacher's ODE step spans (ManiCM/LCM's skip interval)")
    sigma_min: float = Field(0.05, gt=0, description="bottom of the grid, where the student is the identity")
    sigma_max: float = Field(5.0, gt=0, description="top of the grid, the level one-step inference starts from")
    rho: float = Field(7.0, gt=0, description="Karras grid exponent")
    teacher_solver: Literal["euler", "heun"] = Field("heun", description="the teacher's ODE step between levels")
    distance: Literal["l2", "pseudo_huber"] = Field(
        "pseudo_huber", description="d(., .) of the loss: pseudo-Huber (improved consistency training) or L2"
    )
    endpoint_weight: float = Field(
        0.0,
        ge=0.0,
        description="weight of a term added to the consistency loss: the student's one-step plan from trajectory "
        "noise z against the frozen teacher's full sampler run from the same z (direct distillation of the teacher's "
        "noise-to-plan map, Luhman & Luhman 2021), at the states endpoint_rollouts records. Unset in a recipe: 1 "
        "(0 where an experimental variant rules the term out); 0: Algorithm 1's loss only (the ManiCM-style "
        "baseline), about 2.5x faster per step",
    )
    consistency_weight: float = Field(
        1.0,
        ge=0.0,
        description="weight of Algorithm 1's consistency loss beside the endpoint term; 0 (with endpoint_weight > 0) "
        "fits the top level alone and skips the consistency half's teacher calls",
    )
    endpoint_obs_noise: float = Field(
        0.0,
        ge=0.0,
        description="std of Gaussian jitter on the endpoint term's observations (in endpoint_obs_noise_scale's "
        "unit), so the map is taught near the states it sees too. Unset (with the endpoint term): "
        f"{DEFAULT_ENDPOINT_OBS_NOISE} of each dimension's within-episode spread (scale motion); uniform jitter "
        "helped Push-T and dial-turn and cost reach 20 points, whose goal is observed",
    )
    endpoint_obs_noise_scale: Literal["uniform", "motion"] = Field(
        "uniform",
        description="what endpoint_obs_noise is in: uniform, one std for every normalized observation "
        "dimension; motion, a multiple of each dimension's own spread within an episode of the training data (its "
        "std along the episode, averaged over episodes), so what stays put within an episode (a goal, a task "
        "parameter) is not jittered and what moves is jittered as far as it moves. Unset: motion where "
        "endpoint_obs_noise is unset too, else uniform",
    )
    endpoint_observations: str | None = Field(
        None,
        description="plan-inputs file (`fodmp eval TEACHER --record-inputs FILE`, seeds apart from the eval's) whose "
        "observations and initial states the endpoint term draws instead of the batch's",
    )
    endpoint_rollouts: RolloutsSection | None = Field(
        None,
        description="the teacher's own closed-loop plan inputs, recorded as a stage before distill, where the "
        "endpoint term draws its states. Unset (with endpoint_weight > 0 and no endpoint_observations): 60 "
        "episodes from seed 1200000 into teacher.run_dir + '-rollouts'; null: the training batch's own states",
    )
    network: NetworkSection | None = Field(
        None,
        description="the student's own network: a smaller student plans faster, since at batch 1 a forward is the "
        f"time to stream its weights from memory. Unset: the teacher's network at most {DEFAULT_STUDENT_WIDTH} wide, "
        "without dropout, started from init_teacher where that is narrower than the teacher. One of another shape "
        "than the teacher's starts from init_from / init_teacher (or afresh); one that differs only in dropout from "
        "the teacher's weights. null: the teacher's network and weights, as Algorithm 1 initialises the student",
    )
    init_from: str | None = Field(
        None,
        description="a teacher run (or policy file) of the student's network shape, trained on the same data, whose "
        "weights initialise the student instead of a fresh initialisation",
    )
    init_teacher: InitTeacherSection | None = Field(
        None,
        description="the student's starting point, trained as a stage before distill: a teacher of `network`'s "
        "shape on the same data, which then initialises the student as init_from would. Unset: one at "
        "teacher.run_dir + '-init' where the default student is narrower than the teacher and init_from is unset",
    )
    experimental: ExperimentalDistillSection = ExperimentalDistillSection()

    @model_validator(mode="after")
    def _grid(self) -> DistillSection:
        if self.sigma_min >= self.sigma_max:
            raise ValueError(f"sigma_min ({self.sigma_min}) must be below sigma_max ({self.sigma_max})")
        if self.skip >= self.grid_size:
            raise ValueError(f"skip ({self.skip}) must be smaller than grid_size ({self.grid_size})")
        if self.endpoint_observations and self.endpoint_rollouts:
            raise ValueError(
                "give endpoint_observations (a recorded file) or endpoint_rollouts (recorded by fodmp run), not both"
            )
        if self.init_teacher is not None and self.init_from:
            raise ValueError("give init_from (a trained teacher) or init_teacher (trained by fodmp run), not both")
        if self.init_teacher is not None and self.network is None:
            raise ValueError("init_teacher trains a teacher of the student's own network: set distill.network")
        if self.consistency_weight <= 0 and self.endpoint_weight <= 0:
            raise ValueError(
                "consistency_weight and endpoint_weight are both 0: the student would have no loss to learn"
            )
        if self.consistency_weight != 1.0 and self.endpoint_weight <= 0:
            raise ValueError(
                f"consistency_weight {self.consistency_weight} weighs Algorithm 1's loss against the endpoint term; "
                "with endpoint_weight 0 it would only rescale the loss: set endpoint_weight > 0 or leave it at 1"
            )
        if self.endpoint_obs_noise_scale == "motion" and self.endpoint_obs_noise <= 0:
            raise ValueError("endpoint_obs_noise_scale motion scales endpoint_obs_noise: set endpoint_obs_noise > 0")
        if (self.endpoint_obs_noise > 0 or self.endpoint_observations_file) and self.endpoint_weight <= 0:
            raise ValueError("endpoint_obs_noise, endpoint_observations and endpoint_rollouts need endpoint_weight > 0")
        exp = self.experimental
        if self.endpoint_weight > 0 and exp.variant == "paper" and exp.top_input != "noise_projection":
            raise ValueError(
                "endpoint_weight needs the student's noise to stand for the teacher's: experimental.variant "
                f"trajectory or experimental.paper_top_input noise_projection (this recipe's top input is "
                f"{exp.top_input})"
            )
        return self

    @property
    def endpoint_observations_file(self) -> str | None:
        """The plan-inputs file the endpoint term draws its states from: ``endpoint_observations``, or the file
        the ``endpoint_rollouts`` stage writes."""
        if self.endpoint_rollouts is not None:
            return self.endpoint_rollouts.plan_inputs()
        return self.endpoint_observations

    @property
    def init_path(self) -> str | None:
        """The teacher run whose parameter network initialises the student: ``init_from``, or the run the
        ``init_teacher`` stage trains; None where the student starts from the distilled teacher (or afresh)."""
        return self.init_teacher.run_dir if self.init_teacher is not None else self.init_from


class EvalSection(Section):
    """Closed-loop evaluation on held-out seeds (``fodmp eval``, ``fodmp run``)."""

    episodes: int = Field(
        50, ge=1, le=MAX_EVAL_EPISODES, description="episodes per evaluation (held-out seeds from eval.seed on)"
    )
    seed: int = Field(1_000_000, ge=0, le=MAX_SEED, description="first eval episode seed; disjoint from collect seeds")
    workers: int = Field(1, ge=1, le=MAX_WORKERS, description="processes (no output depends on it)")
    max_steps: int | None = Field(None, ge=1, description="episode length; env default when unset")
    latency: str = Field(
        "0",
        description="simulated inference latency: 0 (lockstep: the simulation waits for every plan), measured (each "
        "plan's own compute time), measured*K (K times the policy's median plan time), or a fixed time such as 120ms "
        "(docs/latency.md)",
    )
    lead_ticks: int | Literal["auto"] = Field(
        "auto",
        description="how many ticks before it is to take over a plan is requested; auto: enough for a plan of the "
        "expected latency to be ready when the plan in force has run its horizon.act steps (0 in lockstep)",
    )
    lead_state: Literal["current", "predicted"] = Field(
        "current",
        description="what a plan requested ahead is made from: current (the state at the request; the plan is "
        "indexed by the time since it and takes over at its point lead) or predicted (the commanded state predicted "
        "for its takeover, where it starts: the rule of earlier releases)",
    )

    @model_validator(mode="after")
    def _seeds(self) -> EvalSection:
        _seeds_fit("eval", self.seed, self.episodes)
        return self

    @field_validator("latency")
    @classmethod
    def _latency(cls, text: str) -> str:
        try:
            return LatencyModel.parse(text).describe()
        except UserError as exc:
            raise ValueError(str(exc).removeprefix("--latency ")) from None


class TlsSection(Section):
    """TLS for ``fodmp serve`` and ``fodmp robot`` (``--tls-*`` flags override it)."""

    enabled: bool = Field(False, description="serve over TLS (tls/ endpoints)")
    root_ca: str | None = Field(None, description="PEM file of the certificate authority that signs the peers")
    certificate: str | None = Field(None, description="PEM file of this node's certificate")
    private_key: str | None = Field(None, description="PEM file of this node's private key")
    mutual: bool = Field(False, description="require client certificates signed by root_ca (mutual TLS)")


class ServeSection(Section):
    """``fodmp serve --zenoh``: where the policy node listens and under which key."""

    key: str = Field("fodmp/policy", description="zenoh key prefix: the node answers KEY/plan and KEY/info")
    mode: Literal["peer", "client", "router"] = Field("peer", description="zenoh session mode")
    listen: list[str] = Field(
        default_factory=lambda: ["tcp/127.0.0.1:7447"], description="zenoh endpoints to listen on"
    )
    connect: list[str] = Field(default_factory=list, description="zenoh endpoints to connect to")
    tls: TlsSection = TlsSection()


class Recipe(Section):
    name: str = Field(..., min_length=1, pattern=r"^[A-Za-z0-9_.-]+$", description="the recipe's name, {name} in paths")
    seed: int = Field(0, ge=0, le=MAX_SEED, description="seeds collection, splits, initialisation and training streams")
    env: PluginSection = Field(..., description="the env plugin (name) and its own fields, below")
    decoder: PluginSection = Field(
        PluginSection(name="prodmp"), description="the decoder plugin (name) and its own fields, below"
    )
    data: DataSection = DataSection()
    horizon: HorizonSection = HorizonSection()
    teacher: TeacherSection = TeacherSection()
    distill: DistillSection = DistillSection()
    eval: EvalSection = EvalSection()
    serve: ServeSection = ServeSection()

    _env_config: PluginConfig | None = PrivateAttr(None)

    @model_validator(mode="before")
    @classmethod
    def _default_student(cls, data: Any) -> Any:
        """The distill fields a recipe leaves unset take the default student's values here, where the teacher's
        network is known, so every reader after it (stage keys, `fodmp validate`, a policy's metadata) sees them:
        a student at most DEFAULT_STUDENT_WIDTH wide, started from a teacher of its own shape, with the endpoint
        term at the teacher's own closed-loop states, jittered by DEFAULT_ENDPOINT_OBS_NOISE of each observation
        dimension's motion, for as many steps as the teacher trained (docs/results.md, "One distillation default")."""
        if not isinstance(data, dict):
            return data
        distill = data.get("distill", {})
        if isinstance(distill, BaseModel):
            distill = distill.model_dump(mode="json", exclude_unset=True)
        if not isinstance(distill, dict):
            return data
        distill = {k: v.model_dump(mode="json", exclude_unset=True) if isinstance(v, BaseModel) else v
                   for k, v in distill.items()}  # fmt: skip
        try:
            teacher = TeacherSection.model_validate(data.get("teacher", {}))
        except ValidationError:
            return data  # the section's own validation names what is wrong
        beside = teacher.run_dir.rstrip("/")  # the default stages lie beside the teacher's run directory
        # the student's shape first: the endpoint term is tried below on the section as it will be
        if (
            "network" not in distill
            and distill.get("init_from") is None
            and teacher.network.width > DEFAULT_STUDENT_WIDTH
        ):
            narrowed = {**teacher.network.model_dump(mode="json"), "width": DEFAULT_STUDENT_WIDTH, "dropout": 0.0}
            distill["network"] = narrowed
            optim = distill.get("optim") if isinstance(distill.get("optim"), dict) else {}
            if "lr" not in optim:
                distill["optim"] = {**optim, "lr": DEFAULT_NARROW_STUDENT_LR}
            if "init_teacher" not in distill:
                # beside the teacher's run directory, so a suite's {task} paths keep each task's apart
                distill["init_teacher"] = {"run_dir": f"{beside}-init"}
        if "steps" not in distill:
            # the student trains as long as its teacher: on Push-T the 384-wide students' spread between runs
            # shrank and their margin on the 5-point line grew from 9000 steps to the teacher's 15000
            distill["steps"] = teacher.steps
        weight = distill.get("endpoint_weight", DEFAULT_ENDPOINT_WEIGHT)
        term_on = isinstance(weight, int | float) and weight > 0
        term = {} if "endpoint_weight" in distill else {"endpoint_weight": DEFAULT_ENDPOINT_WEIGHT}
        jitter_unset = "endpoint_obs_noise" not in distill and distill.get("endpoint_obs_noise_scale") != "uniform"
        if term_on and jitter_unset:
            term |= {"endpoint_obs_noise": DEFAULT_ENDPOINT_OBS_NOISE, "endpoint_obs_noise_scale": "motion"}
        if term_on and "endpoint_rollouts" not in distill and distill.get("endpoint_observations") is None:
            term["endpoint_rollouts"] = {"run_dir": f"{beside}-rollouts"}
        if term:
            try:  # the term, where the section takes it (an ablation of Algorithm 1's inputs may rule it out)
                DistillSection.model_validate({**distill, **term})
                distill |= term
            except ValidationError:
                pass
        return {**data, "distill": distill}

    @model_validator(mode="after")
    def _outputs_apart(self) -> Recipe:
        """Each stage writes a path of its own (a stage replaces its output when its inputs change)."""
        outputs = {"data.path": self.data.path, "teacher.run_dir": self.teacher.run_dir}
        outputs["distill.run_dir"] = self.distill.run_dir
        if self.distill.init_teacher is not None:
            outputs["distill.init_teacher.run_dir"] = self.distill.init_teacher.run_dir
        if self.distill.endpoint_rollouts is not None:
            outputs["distill.endpoint_rollouts.run_dir"] = self.distill.endpoint_rollouts.run_dir
        later = ("distill.init_teacher.run_dir", "distill.endpoint_rollouts.run_dir")
        for name in later:
            if name not in outputs:
                continue
            mine = self.path(outputs[name])
            for owner, template in outputs.items():
                if owner == name:
                    continue
                theirs = self.path(template)
                if mine == theirs:
                    raise ValueError(f"{name} is {owner}'s ({template}): give it its own")
                if mine.is_relative_to(theirs) or theirs.is_relative_to(mine):
                    # replacing one (its inputs changed) would delete the other
                    raise ValueError(f"{name} ({outputs[name]}) and {owner} ({template}) lie one inside the other")
        return self

    @model_validator(mode="after")
    def _rollouts_apart_from_eval(self) -> Recipe:
        rollouts = self.distill.endpoint_rollouts
        if rollouts is not None:
            first, last = rollouts.seed, rollouts.seed + rollouts.episodes
            if first < self.eval.seed + self.eval.episodes and self.eval.seed < last:
                raise ValueError(
                    f"distill.endpoint_rollouts seeds {first}..{last - 1} overlap the eval's "
                    f"{self.eval.seed}..{self.eval.seed + self.eval.episodes - 1}: their states are training data "
                    "(give distill.endpoint_rollouts.seed, or eval.seed, seeds of their own)"
                )
        return self

    _decoder_config: PluginConfig | None = PrivateAttr(None)

    def init_teacher_recipe(self) -> Recipe:
        """This recipe with its teacher section made ``distill.init_teacher``'s: ``distill.network``'s shape, the
        init teacher's run directory, steps and dropout, the recipe's teacher settings otherwise."""
        init, network = self.distill.init_teacher, self.distill.network
        assert init is not None and network is not None, "the recipe has no distill.init_teacher"
        dropout = self.teacher.network.dropout if init.dropout is None else init.dropout
        data = self.model_dump(mode="json")
        data["teacher"].update(
            run_dir=init.run_dir,
            steps=self.teacher.steps if init.steps is None else init.steps,
            network={**network.model_dump(mode="json"), "dropout": dropout},
        )
        # The recipe that trains it, validated as any recipe: its teacher is the starting point, and it has no
        # starting point of its own (its run_dir is this one's teacher.run_dir now).
        data["distill"]["init_teacher"] = None
        recipe = Recipe.model_validate(data)
        recipe._env_config, recipe._decoder_config = self._env_config, self._decoder_config
        return recipe

    @property
    def env_config(self) -> PluginConfig:
        assert self._env_config is not None, "recipe was not resolved through load_recipe/resolve_recipe"
        return self._env_config

    @property
    def decoder_config(self) -> PluginConfig:
        assert self._decoder_config is not None, "recipe was not resolved through load_recipe/resolve_recipe"
        return self._decoder_config

    def path(self, template: str) -> Path:
        return Path(template.replace("{name}", self.name))

    def resolved(self) -> dict[str, Any]:
        """The fully resolved recipe, plugin defaults included, as plain JSON-able data."""
        out = self.model_dump(mode="json")
        out["env"] = {"name": self.env.name, **self.env_config.model_dump(mode="json")}
        out["decoder"] = {"name": self.decoder.name, **self.decoder_config.model_dump(mode="json")}
        return out

    def section_digest(self, sections: Iterable[str], resolved: dict[str, Any] | None = None) -> str:
        """SHA-256 over the resolved values of the named sections or dotted fields (stage cache keys);
        ``resolved`` digests an edited copy of :meth:`resolved` instead (the keys of earlier versions)."""
        resolved = self.resolved() if resolved is None else resolved
        chosen = {}
        for name in sorted(sections):
            value: Any = resolved
            for part in name.split("."):
                value = value[part]
            chosen[name] = value
        return hashlib.sha256(json.dumps(chosen, sort_keys=True).encode()).hexdigest()


# ------------------------------------------------------------------------------------------------
# Loading
# ------------------------------------------------------------------------------------------------
