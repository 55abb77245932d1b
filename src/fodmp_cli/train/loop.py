"""The one training loop of fodmp (``train-teacher`` and ``distill`` both run it).

AdamW with linear warm-up then cosine decay (a pure function of the step), gradient-norm clipping, an EMA
of the model for evaluation and export plus optional fixed-decay EMAs (the consistency target network),
metrics in ``metrics.jsonl``, a progress bar, atomic checkpoints that resume bit-exactly after a SIGKILL,
Ctrl-C and SIGTERM that stop with a message saying which checkpoint ``--resume`` continues from, and data
parallelism across the processes ``torchrun`` starts.

A stage supplies the model and a :class:`TrainTask` (batches and loss); everything about optimisation,
reproducibility and files lives here.
"""

from __future__ import annotations

import base64
import copy
import json
import math
import os
import random
import re
import signal
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import IO, Any, Protocol

import numpy as np
import torch
import torch.distributed as dist
from safetensors.torch import load as load_safetensors_bytes
from safetensors.torch import save as save_safetensors_bytes
from torch.nn.parallel import DistributedDataParallel

from fodmp_cli.artifacts import atomic_save_safetensors, atomic_write_bytes, try_lock
from fodmp_cli.errors import StageError
from fodmp_cli.interrupts import Interrupted, signal_number_of, sigterm_interrupts
from fodmp_cli.process_exit import mark_process_group_used
from fodmp_cli.progress import ProgressBar
from fodmp_cli.recipe import DistillSection, TeacherSection
from fodmp_cli.train.checkpoint import Checkpoint, CheckpointStore, cpu_tensors, read_weights

#: name of the evaluation/export EMA in checkpoints and in the ``emas`` a task's loss receives
EMA = "ema"
#: offset of the validation generator's seed: validation draws the same numbers at every evaluation and
#: never touches the training streams
VALIDATION_SEED_OFFSET = 1_000_003
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_RESERVED_METRICS = frozenset(
    {"step", "loss", "lr", "grad_norm", "steps_per_second", "samples_per_second", "val_loss", "wall_time"}
)


@dataclass(frozen=True)
class TrainSettings:
    steps: int
    batch_size: int  # global: each of W ranks draws batch_size // W
    lr: float
    betas: tuple[float, float]
    weight_decay: float
    warmup_steps: int
    grad_clip: float  # max gradient norm; math.inf disables clipping
    ema_decay: float
    checkpoint_every: int
    log_every: int = 50
    val_every: int | None = None
    seed: int = 0
    #: further EMAs with a FIXED decay (no warm-up), e.g. {"target": 0.95} for phi^- in distillation
    extra_emas: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        def need(ok: bool, what: str, value: Any) -> None:
            if not ok:
                raise ValueError(f"TrainSettings.{what}, got {value!r}")

        need(self.steps >= 1, "steps must be at least 1", self.steps)
        need(self.batch_size >= 1, "batch_size must be at least 1", self.batch_size)
        need(self.lr > 0 and math.isfinite(self.lr), "lr must be positive and finite", self.lr)
        need(
            len(self.betas) == 2 and all(0 <= b < 1 for b in self.betas),
            "betas must be two values in [0, 1)",
            self.betas,
        )
        need(self.weight_decay >= 0, "weight_decay must not be negative", self.weight_decay)
        need(self.warmup_steps >= 0, "warmup_steps must not be negative", self.warmup_steps)
        need(self.grad_clip > 0, "grad_clip must be positive (math.inf disables clipping)", self.grad_clip)
        need(0 <= self.ema_decay < 1, "ema_decay must be in [0, 1)", self.ema_decay)
        need(self.checkpoint_every >= 1, "checkpoint_every must be at least 1", self.checkpoint_every)
        need(self.log_every >= 1, "log_every must be at least 1", self.log_every)
        need(self.val_every is None or self.val_every >= 1, "val_every must be None or at least 1", self.val_every)
        need(self.seed >= 0, "seed must not be negative", self.seed)
        for name, decay in self.extra_emas.items():
            need(
                name != EMA and bool(_NAME.match(name)),
                f"extra_emas names must be identifiers other than {EMA!r}",
                name,
            )
            need(0 <= decay < 1, f"extra_emas[{name!r}] must be in [0, 1)", decay)
        object.__setattr__(self, "betas", (float(self.betas[0]), float(self.betas[1])))
        object.__setattr__(self, "extra_emas", {k: float(v) for k, v in self.extra_emas.items()})

    def as_json(self) -> dict[str, Any]:
        data = asdict(self)
        data["betas"] = list(self.betas)
        return data

    @property
    def ema_decays(self) -> dict[str, float]:
        return {EMA: self.ema_decay, **self.extra_emas}


class TrainTask(Protocol):
    """What a stage plugs into :func:`train`.

    ``generator`` is a CPU ``torch.Generator`` (so the data stream is the same on every device); move what
    it draws to ``device``. Under DDP ``model`` is the DDP wrapper: call it once per step so gradients are
    all-reduced, and return metrics with the same keys on every rank.
    """

    def sample_batch(
        self, generator: torch.Generator, batch_size: int, device: torch.device
    ) -> dict[str, torch.Tensor]: ...

    def loss(
        self,
        model: torch.nn.Module,
        batch: dict[str, torch.Tensor],
        emas: dict[str, torch.nn.Module],
        generator: torch.Generator,
    ) -> tuple[torch.Tensor, dict[str, float]]: ...

    def validation_loss(
        self, model: torch.nn.Module, generator: torch.Generator, device: torch.device
    ) -> float | None: ...


class TrainingInterrupted(Interrupted):
    """Ctrl-C or SIGTERM stopped :func:`train`: the message names the step reached, the last complete checkpoint
    (intact: checkpoints are committed atomically) and ``--resume``."""


def _interrupted(
    exc: KeyboardInterrupt, description: str, step: int | None, total: int, store: CheckpointStore
) -> TrainingInterrupted:
    """``exc`` (Ctrl-C, or SIGTERM by :func:`~fodmp_cli.interrupts.sigterm_interrupts`) said in full: where it stopped
    (``step``, None outside the loop) and what ``--resume`` continues from."""
    signum = signal_number_of(exc)
    where = f"at step {step} of {total}" if step is not None else f"(training to {total} steps)"
    committed = store.pointer_step()
    if committed is None:
        then = "no checkpoint was complete yet: --resume starts it over"
    else:
        then = (
            f"the last complete checkpoint, step {committed} ({store.meta_path(committed)}), is intact: the same "
            "command with --resume continues from it"
        )
    message = f"{description} stopped {where} by {signal.Signals(signum).name}; {then} (fodmp run resumes by itself)"
    return TrainingInterrupted(message, signum)


@dataclass
class TrainResult:
    steps: int
    final_loss: float  # mean training loss over the last logging window
    ema: torch.nn.Module
    model: torch.nn.Module
    seconds: float  # wall time of the optimisation steps this call ran
    samples_per_second: float  # global (all ranks)
    resumed_from: int | None
    world_size: int


# ---------------------------------------------------------------------------------------------------------
# small pure pieces


def resolve_device(name: str) -> torch.device:
    """``auto`` (CUDA when available, else CPU), ``cpu``, ``cuda`` or ``cuda:N``."""
    text = name.strip().lower()
    if text == "cpu":
        return torch.device("cpu")
    if text == "auto":
        return torch.device("cuda", torch.cuda.current_device()) if torch.cuda.is_available() else torch.device("cpu")
    match = re.fullmatch(r"cuda(?::(\d+))?", text)
    if match is None:
        raise ValueError(f"unknown device {name!r}: expected auto, cpu, cuda or cuda:N")
    if not torch.cuda.is_available():
        why = "this torch build has no CUDA" if torch.version.cuda is None else "no CUDA GPU is visible"
        raise ValueError(f"device {name!r} was asked for, but {why}; use --device cpu (or auto)")
    index = int(match.group(1)) if match.group(1) is not None else torch.cuda.current_device()
    if index >= torch.cuda.device_count():
        raise ValueError(f"device {name!r} does not exist: {torch.cuda.device_count()} CUDA device(s) visible")
    return torch.device("cuda", index)


def load_weights(path: Path) -> dict[str, torch.Tensor]:
    """The state dict in a model file written by :func:`train` (``model.safetensors``/``model_raw.safetensors``)."""
    return read_weights(path)


def lr_at(step: int, settings: TrainSettings) -> float:
    """Learning rate of optimizer step ``step`` (0-based): linear warm-up to ``lr`` over ``warmup_steps``,
    then half a cosine down to 0 at ``steps``. A pure function of the step, so resuming needs no state."""
    if step < settings.warmup_steps:
        return settings.lr * (step + 1) / settings.warmup_steps
    span = max(1, settings.steps - settings.warmup_steps)
    progress = min(1.0, (step - settings.warmup_steps) / span)
    return settings.lr * 0.5 * (1.0 + math.cos(math.pi * progress))


def ema_decay_at(decay: float, step: int) -> float:
    """The warmed-up EMA decay for the update after 0-based step ``step``: young EMAs follow the model closely."""
    return min(decay, (1 + step) / (10 + step))


@torch.no_grad()
def update_ema(ema: torch.nn.Module, model: torch.nn.Module, decay: float) -> None:
    """``ema <- decay * ema + (1 - decay) * model`` for parameters; buffers (e.g. norm statistics) are copied."""
    ema_params = list(ema.parameters())
    params = [p.detach() for p in model.parameters()]
    if len(ema_params) != len(params):
        raise ValueError(f"EMA has {len(ema_params)} parameters, the model {len(params)}")
    torch._foreach_mul_(ema_params, decay)
    torch._foreach_add_(ema_params, params, alpha=1.0 - decay)
    for ema_buffer, buffer in zip(ema.buffers(), model.buffers(), strict=True):
        ema_buffer.copy_(buffer)


# ---------------------------------------------------------------------------------------------------------
# processes (torchrun) and RNG streams


@dataclass(frozen=True)
class _Ranks:
    rank: int
    world_size: int
    local_rank: int
    create_group: bool  # False when single-process or when the caller already initialised the group

    @property
    def active(self) -> bool:
        return self.world_size > 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def _ranks_from_env() -> _Ranks:
    if dist.is_available() and dist.is_initialized():
        return _Ranks(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")), False)
    names = ("RANK", "WORLD_SIZE", "LOCAL_RANK")
    if not all(n in os.environ for n in names):
        return _Ranks(0, 1, 0, False)
    try:
        rank, world, local = (int(os.environ[n]) for n in names)
    except ValueError:
        raise ValueError(
            "RANK, WORLD_SIZE and LOCAL_RANK must be integers (as torchrun sets them), got "
            + ", ".join(f"{n}={os.environ[n]!r}" for n in names)
        ) from None
    if world == 1:  # one process needs no group and no DDP wrapper
        return _Ranks(0, 1, local, False)
    return _Ranks(rank, world, local, True)


def _stream_seeds(seed: int, rank: int) -> tuple[int, int, int]:
    # Distinct seeds per stream: seeding torch's global RNG and the batch generator with the same number
    # would make dropout masks and the task's noise identical sequences.
    torch_seed, numpy_seed, python_seed = np.random.SeedSequence([seed, rank]).generate_state(3, dtype=np.uint32)
    return int(torch_seed), int(numpy_seed), int(python_seed)


def _seed_everything(seed: int, rank: int, generator: torch.Generator) -> None:
    torch_seed, numpy_seed, python_seed = _stream_seeds(seed, rank)
    torch.manual_seed(torch_seed)  # CPU and every CUDA device
    np.random.seed(numpy_seed)
    random.seed(python_seed)
    generator.manual_seed(seed + rank)


def _b64(t: torch.Tensor) -> str:
    return base64.b64encode(t.cpu().numpy().tobytes()).decode("ascii")


def _capture_rank_state(generator: torch.Generator, device: torch.device, window: dict[str, Any]) -> dict[str, Any]:
    """This rank's RNG streams and logging window, as JSON-able data (tensors base64) for the gather."""
    np_state = np.random.get_state(legacy=True)
    py_version, py_internal, py_gauss = random.getstate()
    tensors = {"torch_cpu": _b64(torch.get_rng_state()), "batch_generator": _b64(generator.get_state())}
    if device.type == "cuda":
        tensors["torch_cuda"] = _b64(torch.cuda.get_rng_state(device))
    return {
        "tensors": tensors,
        "numpy": {
            "bit_generator": np_state[0],
            "key": np_state[1].tolist(),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached_gaussian": float(np_state[4]),
        },
        "python": {"version": py_version, "internal": list(py_internal), "gauss_next": py_gauss},
        "window": window,
    }


def _restore_rank_state(
    ckpt: Checkpoint, rank: int, generator: torch.Generator, device: torch.device
) -> dict[str, Any]:
    """Restore this rank's RNG streams from ``ckpt``; returns its logging window."""
    t = ckpt.tensors
    torch.set_rng_state(t[f"rng.{rank}.torch_cpu"])
    generator.set_state(t[f"rng.{rank}.batch_generator"])
    cuda_key = f"rng.{rank}.torch_cuda"
    if device.type == "cuda" and cuda_key in t:
        torch.cuda.set_rng_state(t[cuda_key], device)
    state = ckpt.meta["ranks"][rank]
    npm = state["numpy"]
    np.random.set_state(
        (
            npm["bit_generator"],
            np.asarray(npm["key"], dtype=np.uint32),
            npm["pos"],
            npm["has_gauss"],
            npm["cached_gaussian"],
        )
    )
    pym = state["python"]
    random.setstate((pym["version"], tuple(pym["internal"]), pym["gauss_next"]))
    return state["window"]


def _gather_rank_states(state: dict[str, Any], ranks: _Ranks, device: torch.device) -> list[dict[str, Any]]:
    """Every rank's state on rank 0 (others get []). Bytes in uint8 tensors: ``*_object`` collectives pickle."""
    if not ranks.active:
        return [state]
    data = torch.frombuffer(bytearray(json.dumps(state).encode()), dtype=torch.uint8).to(device)
    size = torch.tensor([data.numel()], dtype=torch.int64, device=device)
    sizes = [torch.zeros_like(size) for _ in range(ranks.world_size)]
    dist.all_gather(sizes, size)
    longest = int(max(s.item() for s in sizes))
    padded = torch.zeros(longest, dtype=torch.uint8, device=device)
    padded[: data.numel()] = data
    parts = [torch.empty_like(padded) for _ in range(ranks.world_size)]
    dist.all_gather(parts, padded)
    if not ranks.main:
        return []
    return [json.loads(p[: int(s.item())].cpu().numpy().tobytes()) for p, s in zip(parts, sizes, strict=True)]


def _broadcast_int(value: int, ranks: _Ranks, device: torch.device) -> int:
    if not ranks.active:
        return value
    t = torch.tensor([value], dtype=torch.int64, device=device)
    dist.broadcast(t, src=0)
    return int(t.item())


def _broadcast_bytes(data: bytes, ranks: _Ranks, device: torch.device) -> bytes:
    size = _broadcast_int(len(data), ranks, device)
    buffer = torch.zeros(size, dtype=torch.uint8, device=device)
    if ranks.main:
        buffer.copy_(torch.frombuffer(bytearray(data), dtype=torch.uint8))
    dist.broadcast(buffer, src=0)
    return buffer.cpu().numpy().tobytes()


def _share_checkpoint(
    ckpt: Checkpoint | None, ranks: _Ranks, device: torch.device, store: CheckpointStore
) -> Checkpoint | None:
    """Rank 0's checkpoint on every rank, sent as bytes (no shared file system needed, nothing pickled);
    each rank then takes its own entry of the per-rank RNG states."""
    if not ranks.active:
        return ckpt
    step = _broadcast_int(-1 if ckpt is None else ckpt.step, ranks, device)
    if step < 0:
        return None
    tensors = _broadcast_bytes(save_safetensors_bytes(cpu_tensors(ckpt.tensors)) if ckpt else b"", ranks, device)
    meta = _broadcast_bytes(json.dumps(ckpt.meta).encode() if ckpt else b"", ranks, device)
    if ckpt is not None:
        return ckpt
    return Checkpoint(
        step=step, tensors=load_safetensors_bytes(tensors), meta=json.loads(meta), path=store.meta_path(step)
    )


@contextmanager
def _rng_preserved(device: torch.device) -> Iterator[None]:
    """Validation may draw from the global RNGs: restore them so it never changes the training run."""
    np_state, py_state = np.random.get_state(), random.getstate()
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        yield
    np.random.set_state(np_state)
    random.setstate(py_state)


# ---------------------------------------------------------------------------------------------------------
# checkpoint contents


def _optimizer_tensors(optimizer: torch.optim.Optimizer, names: list[str]) -> tuple[dict[str, torch.Tensor], dict]:
    sd = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, Any] = {}
    for index, param_state in sd["state"].items():
        for key, value in param_state.items():
            if isinstance(value, torch.Tensor):
                tensors[f"optim.{names[index]}.{key}"] = value
            else:
                scalars[f"{names[index]}.{key}"] = value
    groups = [{k: list(v) if isinstance(v, tuple) else v for k, v in g.items()} for g in sd["param_groups"]]
    return tensors, {"param_names": names, "param_groups": groups, "scalar_state": scalars}


def _load_optimizer(optimizer: torch.optim.Optimizer, ckpt: Checkpoint, names: list[str]) -> None:
    meta = ckpt.meta["optimizer"]
    if meta["param_names"] != names:
        raise ValueError(
            f"cannot resume from {ckpt.path}: the checkpoint's optimizer covers parameters "
            f"{_short(meta['param_names'])}, this model trains {_short(names)}"
        )
    state: dict[int, dict[str, Any]] = {}
    for index, name in enumerate(names):
        prefix = f"optim.{name}."
        entry = {
            k[len(prefix) :]: v for k, v in ckpt.tensors.items() if k.startswith(prefix) and "." not in k[len(prefix) :]
        }
        entry.update(
            {
                k[len(name) + 1 :]: v
                for k, v in meta["scalar_state"].items()
                if k.startswith(f"{name}.") and "." not in k[len(name) + 1 :]
            }
        )
        if entry:
            state[index] = entry
    groups = [
        {k: tuple(v) if isinstance(v, list) and k != "params" else v for k, v in g.items()}
        for g in meta["param_groups"]
    ]
    optimizer.load_state_dict({"state": state, "param_groups": groups})


def _short(items: list[str], n: int = 4) -> str:
    return "[" + ", ".join(items[:n]) + (f", ... ({len(items)} in all)" if len(items) > n else "") + "]"


def _check_fits(ckpt: Checkpoint, prefix: str, expected: dict[str, torch.Tensor], what: str) -> dict[str, torch.Tensor]:
    """The checkpoint's tensors under ``prefix``; ValueError naming every mismatch with ``expected``."""
    found = {k[len(prefix) :]: v for k, v in ckpt.tensors.items() if k.startswith(prefix)}
    problems = [f"missing {k!r}" for k in expected if k not in found]
    problems += [f"unexpected {k!r}" for k in found if k not in expected]
    for k, want in expected.items():
        have = found.get(k)
        if have is not None and (tuple(have.shape) != tuple(want.shape) or have.dtype != want.dtype):
            problems.append(
                f"{k!r} is {list(have.shape)} {str(have.dtype).removeprefix('torch.')} in the "
                f"checkpoint but {list(want.shape)} {str(want.dtype).removeprefix('torch.')} here"
            )
    if problems:
        more = f" (and {len(problems) - 6} more)" if len(problems) > 6 else ""
        raise ValueError(
            f"cannot resume from {ckpt.path}: it does not fit this {what}: " + "; ".join(problems[:6]) + more
        )
    return found


def _check_settings(ckpt: Checkpoint, settings: TrainSettings, world_size: int) -> list[str]:
    """ValueError for what makes the checkpoint unusable; notes on settings that changed."""
    meta = ckpt.meta
    if meta["world_size"] != world_size:
        raise ValueError(
            f"cannot resume from {ckpt.path}: it was written by {meta['world_size']} process(es), "
            f"this run has {world_size}; resume with the same torchrun --nproc-per-node"
        )
    if set(meta["emas"]) != set(settings.ema_decays):
        raise ValueError(
            f"cannot resume from {ckpt.path}: it holds EMAs {sorted(meta['emas'])}, the settings "
            f"ask for {sorted(settings.ema_decays)}"
        )
    if ckpt.step > settings.steps:
        raise ValueError(
            f"cannot resume from {ckpt.path}: it is at step {ckpt.step}, beyond the {settings.steps} steps asked for"
        )
    saved, now = meta["settings"], settings.as_json()
    return [f"{k} changed from {saved.get(k)!r} to {now[k]!r}" for k in now if saved.get(k) != now[k]]


# ---------------------------------------------------------------------------------------------------------
# metrics


def _truncate_metrics(path: Path, step: int) -> None:
    """Drop rows beyond ``step`` (and a row torn by a kill mid-write) so the log continues the checkpoint."""
    if not path.exists():
        return
    kept = []
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict) and isinstance(row.get("step"), int) and row["step"] <= step:
            kept.append(line + "\n")
    atomic_write_bytes(path, "".join(kept).encode())


class _Window:
    """Sums over the steps since the last metrics row (saved in checkpoints, so a resumed log is exact)."""

    def __init__(self, device: torch.device, saved: dict[str, Any] | None = None) -> None:
        saved = saved or {}
        self.device = device
        self.steps: int = saved.get("steps", 0)
        # Device tensors: adding a loss needs no host sync; .item() happens only when a row is written.
        self.loss = torch.tensor(saved.get("loss_sum", 0.0), dtype=torch.float64, device=device)
        self.grad_norm = torch.tensor(saved.get("grad_norm_sum", 0.0), dtype=torch.float64, device=device)
        self.metrics: dict[str, list[float]] = {k: list(v) for k, v in saved.get("metrics", {}).items()}
        self.last_loss: float | None = saved.get("last_loss")

    def add(self, loss: torch.Tensor, grad_norm: torch.Tensor, metrics: dict[str, float]) -> None:
        self.steps += 1
        self.loss += loss.detach().double()
        self.grad_norm += grad_norm.detach().double()
        for key, value in metrics.items():
            total = self.metrics.setdefault(key, [0.0, 0.0])
            total[0] += float(value)
            total[1] += 1.0

    def reduced(self, ranks: _Ranks) -> tuple[float, float, dict[str, float]]:
        """Means over the window and over ranks: (loss, grad_norm, task metrics)."""
        keys = sorted(self.metrics)
        values = torch.cat(
            [
                torch.stack([self.loss, self.grad_norm]),
                torch.tensor(
                    [self.metrics[k][0] / self.metrics[k][1] for k in keys], dtype=torch.float64, device=self.device
                ),
            ]
        )
        if ranks.active:
            dist.all_reduce(values)
            values /= ranks.world_size
        out = values.tolist()
        steps = max(self.steps, 1)
        return out[0] / steps, out[1] / steps, dict(zip(keys, out[2:], strict=True))

    def reset(self, last_loss: float) -> None:
        self.steps = 0
        self.loss.zero_()
        self.grad_norm.zero_()
        self.metrics = {}
        self.last_loss = last_loss

    def as_json(self) -> dict[str, Any]:
        return {
            "steps": self.steps,
            "loss_sum": self.loss.item(),
            "grad_norm_sum": self.grad_norm.item(),
            "metrics": self.metrics,
            "last_loss": self.last_loss,
        }


# ---------------------------------------------------------------------------------------------------------
# the loop


def train(
    model: torch.nn.Module,
    task: TrainTask,
    settings: TrainSettings,
    run_dir: Path,
    *,
    resume: bool = False,
    device: str = "auto",
    quiet: bool = False,
    description: str = "train",
) -> TrainResult:
    """Optimise ``model`` on ``task`` for ``settings.steps`` steps, writing everything under ``run_dir``.

    Files: ``metrics.jsonl``, ``checkpoints/`` (resume points), and at the end ``model.safetensors``
    (EMA weights) and ``model_raw.safetensors`` (the trained weights). Under torchrun only rank 0 writes.
    ValueError for bad settings, an existing run without ``resume``, or a checkpoint that does not fit.
    """
    run_dir = Path(run_dir)
    ranks = _ranks_from_env()
    dev = resolve_device(device)
    if ranks.active and dev.type == "cuda":
        dev = torch.device("cuda", ranks.local_rank)
        torch.cuda.set_device(dev)
    if settings.batch_size % ranks.world_size:
        raise ValueError(
            f"batch_size {settings.batch_size} is not divisible by the {ranks.world_size} "
            "processes: each draws batch_size / processes samples"
        )
    store = CheckpointStore(run_dir / "checkpoints")
    created_group = False
    if ranks.create_group:
        dist.init_process_group(backend="nccl" if dev.type == "cuda" else "gloo")
        created_group = True
        mark_process_group_used()
    lock: IO[str] | None = None
    try:
        with sigterm_interrupts():
            # Rank 0 alone looks at the run directory (the other ranks may not even see it) and tells the rest.
            problem = _OK
            if ranks.main:
                if not resume and store.has_any():
                    problem = _EXISTING_RUN
                else:
                    run_dir.mkdir(parents=True, exist_ok=True)
                    lock = try_lock(run_dir / ".train.lock")  # two writers would interleave checkpoints
                    problem = _OK if lock is not None else _LOCKED
            problem = _broadcast_int(problem, ranks, dev)
            if problem == _EXISTING_RUN:
                raise ValueError(
                    f"{run_dir} already holds checkpoints of a training run; pass --resume to "
                    "continue it, or choose another run directory"
                )
            if problem == _LOCKED:
                raise ValueError(f"{run_dir} is in use by another training process")
            return _train(
                model,
                task,
                settings,
                run_dir,
                store,
                ranks,
                dev,
                resume=resume,
                quiet=quiet or not ranks.main,
                description=description,
            )
    except TrainingInterrupted:
        raise
    except KeyboardInterrupt as exc:
        raise _interrupted(exc, description, None, settings.steps, store) from None
    finally:
        if lock is not None:
            lock.close()
        if created_group:
            dist.destroy_process_group()


_OK, _EXISTING_RUN, _LOCKED = 0, 1, 2


def _train(
    model: torch.nn.Module,
    task: TrainTask,
    settings: TrainSettings,
    run_dir: Path,
    store: CheckpointStore,
    ranks: _Ranks,
    device: torch.device,
    *,
    resume: bool,
    quiet: bool,
    description: str,
) -> TrainResult:
    model.to(device)
    model.train()
    trainable = [(n, p) for n, p in model.named_parameters() if p.requires_grad]
    if not trainable:
        raise ValueError("the model has no trainable parameters")
    param_names = [n for n, _ in trainable]
    generator = torch.Generator()  # CPU: the data stream does not depend on the device
    _seed_everything(settings.seed, ranks.rank, generator)
    optimizer = torch.optim.AdamW(
        [p for _, p in trainable], lr=lr_at(0, settings), betas=settings.betas, weight_decay=settings.weight_decay
    )
    metrics_path = run_dir / "metrics.jsonl"
    bar = ProgressBar(description, total=settings.steps, quiet=quiet, unit="steps")

    with bar:
        # -- where to start: rank 0 picks, reads and verifies the checkpoint and shares it with the others
        ckpt: Checkpoint | None = None
        if resume:
            if ranks.main:
                ckpt, notes = store.latest()
                for note in notes:
                    bar.log(f"warning: {note}")
            ckpt = _share_checkpoint(ckpt, ranks, device, store)
            if ckpt is None:
                bar.log(f"{description}: no complete checkpoint in {store.directory}; starting fresh")
        if ckpt is not None:
            for note in _check_settings(ckpt, settings, ranks.world_size):
                bar.log(f"warning: resuming with {note}")
            model.load_state_dict(_check_fits(ckpt, "model.", model.state_dict(), "model"))
        module = model
        # Copies made before DDP sees the model (a copy made after would carry DDP's gradient hooks).
        emas = {name: copy.deepcopy(module).requires_grad_(False).eval() for name in settings.ema_decays}
        ddp_model: torch.nn.Module = model
        if ranks.active:
            # DDP broadcasts rank 0's weights, so every rank starts (and stays) identical.
            ddp_model = DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
        for name, ema in emas.items():
            if ckpt is not None:
                ema.load_state_dict(_check_fits(ckpt, f"ema.{name}.", ema.state_dict(), f"model (EMA {name!r})"))
            else:  # start as copies of the (broadcast) model: the caller may have initialised it from a teacher
                ema.load_state_dict(module.state_dict())
        if ckpt is not None:
            _load_optimizer(optimizer, ckpt, param_names)
            window = _Window(device, _restore_rank_state(ckpt, ranks.rank, generator, device))
            start = ckpt.step
            bar.log(f"{description}: resuming from step {start} ({ckpt.path})")
        else:
            window = _Window(device)
            start = 0
        if ranks.main:
            if ckpt is not None:
                store.remove_after(start)
                _truncate_metrics(metrics_path, start)
            else:
                atomic_write_bytes(metrics_path, b"")
        bar.update(completed=start)

        def save_checkpoint(step: int) -> None:
            states = _gather_rank_states(_capture_rank_state(generator, device, window.as_json()), ranks, device)
            if not ranks.main:
                return
            rng_tensors: dict[str, torch.Tensor] = {}
            for r, state in enumerate(states):
                for key, encoded in state.pop("tensors").items():
                    rng_tensors[f"rng.{r}.{key}"] = torch.frombuffer(
                        bytearray(base64.b64decode(encoded)), dtype=torch.uint8
                    )
            optim_tensors, optim_meta = _optimizer_tensors(optimizer, param_names)
            tensors = {f"model.{k}": v for k, v in module.state_dict().items()}
            for name, ema in emas.items():
                tensors.update({f"ema.{name}.{k}": v for k, v in ema.state_dict().items()})
            tensors.update(optim_tensors)
            tensors.update(rng_tensors)
            meta = {
                "settings": settings.as_json(),
                "world_size": ranks.world_size,
                "emas": settings.ema_decays,
                "optimizer": optim_meta,
                "ranks": states,
                "torch_version": torch.__version__,
                "wall_time": time.time(),
            }
            store.save(step, tensors, meta)

        def check_finite(loss: float, grad_norm: float, step: int) -> None:
            if not (math.isfinite(loss) and math.isfinite(grad_norm)):
                committed = store.pointer_step() if ranks.main else None
                raise StageError(
                    f"{description}: training diverged before step {step} (loss {loss}, gradient norm "
                    f"{grad_norm}); the last checkpoint ({'none' if committed is None else f'step {committed}'}) "
                    "is intact: lower the learning rate or raise warm-up, then resume or restart"
                )

        metrics_file = open(metrics_path, "a") if ranks.main else None  # noqa: SIM115 - closed in finally
        local_batch = settings.batch_size // ranks.world_size
        timed_steps, window_started = 0, time.perf_counter()
        loop_started = window_started
        step = start
        loss_status, val_status = "", ""  # the progress status: the last logged loss and validation loss
        try:
            for step_index in range(start, settings.steps):
                lr = lr_at(step_index, settings)
                for group in optimizer.param_groups:
                    group["lr"] = lr
                batch = task.sample_batch(generator, local_batch, device)
                loss, task_metrics = task.loss(ddp_model, batch, emas, generator)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                grad_norm = torch.nn.utils.clip_grad_norm_(module.parameters(), settings.grad_clip)
                optimizer.step()
                for name, ema in emas.items():
                    decay = ema_decay_at(settings.ema_decay, step_index) if name == EMA else settings.extra_emas[name]
                    update_ema(ema, module, decay)
                step = step_index + 1
                window.add(loss, grad_norm, task_metrics)
                timed_steps += 1
                bar.advance(1)

                row: dict[str, Any] = {}
                if step % settings.log_every == 0 or step == settings.steps:
                    mean_loss, mean_grad, means = window.reduced(ranks)
                    check_finite(mean_loss, mean_grad, step)
                    elapsed = max(time.perf_counter() - window_started, 1e-9)
                    row = {
                        "step": step,
                        "loss": mean_loss,
                        "lr": lr,
                        "grad_norm": mean_grad,
                        "steps_per_second": timed_steps / elapsed,
                        "samples_per_second": timed_steps * settings.batch_size / elapsed,
                        "wall_time": time.time(),
                    }
                    row.update({(f"task_{k}" if k in _RESERVED_METRICS else k): v for k, v in means.items()})
                    window.reset(mean_loss)
                    timed_steps, window_started = 0, time.perf_counter()
                    loss_status = f"loss {mean_loss:.4g}"
                    bar.advance(0, status=", ".join(filter(None, (loss_status, val_status))))
                if (
                    settings.val_every is not None
                    and ranks.main
                    and (step % settings.val_every == 0 or step == settings.steps)
                ):
                    val = _validation_loss(task, emas[EMA], settings, device)
                    if val is not None:
                        row.update({"step": step, "val_loss": val})
                        val_status = f"val loss {val:.4g} at step {step}"
                        bar.advance(0, status=", ".join(filter(None, (loss_status, val_status))))
                if row and metrics_file is not None:
                    metrics_file.write(json.dumps(row) + "\n")
                    metrics_file.flush()
                if step % settings.checkpoint_every == 0 or step == settings.steps:
                    if window.steps:  # never commit weights a diverged window produced
                        mean_loss, mean_grad, _ = window.reduced(ranks)
                        check_finite(mean_loss, mean_grad, step)
                    save_checkpoint(step)
        except TrainingInterrupted:
            raise
        except KeyboardInterrupt as exc:
            raise _interrupted(exc, description, step, settings.steps, store) from None
        finally:
            if metrics_file is not None:
                metrics_file.close()
        seconds = time.perf_counter() - loop_started
        ran = step - start

        if ranks.main:
            for filename, source, kind in (
                ("model.safetensors", emas[EMA], "ema"),
                ("model_raw.safetensors", module, "raw"),
            ):
                atomic_save_safetensors(
                    run_dir / filename, cpu_tensors(source.state_dict()), metadata={"weights": kind, "step": str(step)}
                )
        if ranks.active:
            dist.barrier()  # every rank returns only once the model files exist
        if start == settings.steps:
            bar.log(f"{description}: already complete at step {start}; model files rewritten")
    final = window.last_loss
    return TrainResult(
        steps=step,
        final_loss=float("nan") if final is None else final,
        ema=emas[EMA],
        model=module,
        seconds=seconds,
        samples_per_second=ran * settings.batch_size / seconds if ran and seconds > 0 else 0.0,
        resumed_from=None if ckpt is None else ckpt.step,
        world_size=ranks.world_size,
    )


def _validation_loss(
    task: TrainTask, ema: torch.nn.Module, settings: TrainSettings, device: torch.device
) -> float | None:
    generator = torch.Generator().manual_seed(settings.seed + VALIDATION_SEED_OFFSET)
    with _rng_preserved(device), torch.no_grad():
        value = task.validation_loss(ema, generator, device)
    return None if value is None else float(value)


def train_settings(
    cfg: TeacherSection | DistillSection, steps: int | None, seed: int, extra_emas: dict[str, float] | None = None
) -> TrainSettings:
    """The training loop's settings from a teacher or distill recipe section (``steps`` overrides)."""

    return TrainSettings(
        steps=steps or cfg.steps,
        batch_size=cfg.batch_size,
        lr=cfg.optim.lr,
        betas=tuple(cfg.optim.betas),
        weight_decay=cfg.optim.weight_decay,
        warmup_steps=cfg.optim.warmup_steps,
        grad_clip=cfg.optim.grad_clip,
        ema_decay=cfg.ema_decay,
        checkpoint_every=cfg.checkpoint_every,
        val_every=cfg.checkpoint_every,
        seed=seed,
        extra_emas=extra_emas or {},
    )
