"""Sizes of the models a ``model`` block describes, computed without allocating them (networks built on torch's
``meta`` device): the tensors a policy file must hold, and about how much memory training one takes."""

from __future__ import annotations

from typing import Any

import torch

from fodmp_cli.models.denoiser import network_shapes, parameter_network

#: float32 copies of the parameters training keeps: weights, gradients, AdamW's two moments, the EMA, and the
#: checkpoint being written
TRAINING_COPIES = 6
#: float32 activations a sample keeps per unit of network width and per block for the backward pass: an upper
#: estimate for the residual MLP (LayerNorm, FiLM, two Linears and a GELU per block, each output kept, and their
#: gradients), not a measurement: the check it feeds refuses what cannot fit by orders of magnitude
ACTIVATIONS_PER_WIDTH_AND_BLOCK = 16
FLOAT32 = 4


def policy_networks(model_meta: dict[str, Any], kind: str) -> dict[str, dict[str, Any]]:
    """The network sections of a policy model: its own, and a student's carried teacher."""
    networks = {"net": model_meta["network"]}
    student = model_meta.get("student") or {}
    if kind == "student" and student.get("carries_teacher"):
        # Files from before distill.network have no teacher_network: their student's network is the teacher's.
        networks["teacher_net"] = student.get("teacher_network") or model_meta["network"]
    return networks


def policy_tensor_shapes(model_meta: dict[str, Any], kind: str) -> dict[str, tuple[int, ...] | None]:
    """The ``model.`` tensors a policy file of this model block holds and their shapes (``None``: a shape that
    follows from the decoder's rank, not from the metadata alone: a student's noise basis)."""
    shapes: dict[str, tuple[int, ...] | None] = {}
    with torch.device("meta"):
        for prefix, network in policy_networks(model_meta, kind).items():
            for name, tensor in parameter_network(model_meta, network).state_dict().items():
                shapes[f"model.{prefix}.{name}"] = tuple(tensor.shape)
    if kind == "student" and (model_meta.get("student") or {}).get("top_noise_projection"):
        shapes["model.top_noise_basis"] = None
    return shapes


def network_parameters(model_meta: dict[str, Any], network: dict[str, Any] | None = None) -> int:
    """Parameters of the model block's network (or of ``network``), from two builds of depth 1 and 2: every block of
    either kind is the same, and building a hundred thousand of them (even on the meta device) takes minutes."""
    sizes = dict(model_meta["network"] if network is None else network)

    def count(depth: int) -> int:
        with torch.device("meta"):
            return sum(p.numel() for p in parameter_network(model_meta, {**sizes, "depth": depth}).parameters())

    one, two = count(1), count(2)
    return one + (int(sizes["depth"]) - 1) * (two - one)


def training_bytes(model_meta: dict[str, Any], batch_size: int, frozen: list[dict[str, Any]] | None = None) -> int:
    """About how many bytes training the model block's network at ``batch_size`` takes, with ``frozen`` networks
    (a distilled teacher) beside it: parameter copies, the batch, and the activations its backward pass keeps."""
    shapes = network_shapes(model_meta)
    trained = network_parameters(model_meta)
    held = sum(network_parameters(model_meta, n) for n in frozen or [])
    network = model_meta["network"]
    window = shapes.obs_steps * shapes.obs_dim + 4 * shapes.pred_steps * shapes.dof + shapes.num_params
    per_sample = ACTIVATIONS_PER_WIDTH_AND_BLOCK * int(network["width"]) * int(network["depth"]) + 4 * window
    if network["kind"] == "transformer":  # every block keeps its attention maps, per head and token pair
        tokens = shapes.pred_steps + shapes.obs_steps + 2
        per_sample += int(network["depth"]) * int(network.get("heads", 1)) * tokens * tokens
    return FLOAT32 * (TRAINING_COPIES * trained + held + batch_size * per_sample * (1 + len(frozen or [])))
