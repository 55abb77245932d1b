"""One plan at batch 1 with warm and with cold caches: why a one-step student's eval-loop latency sits far above its
tight-loop latency (issue 32's 10x goal).

In the eval loop every plan starts after a simulator step, which pushes the planner's weights and the code of each
numpy/torch call out of the caches; a one-step student pays that once per plan, as MPD does across all its levels.
This probe times ``Policy.plan`` either right after another plan (warm) or after writing 64 MB (cold), one thread,
and with ``--pieces`` splits a fused one-step student's cold plan into its steps (the condition's checks, the noise
draw, the input product, each block's LayerNorm, products and GELU, the head), timed by running the plan's own
arrays through the same numpy calls its ``plan_flat`` and ``NumpyCore`` make.

    python benchmarks/cold_plan.py runs/metaworld-button-press/student-d3 runs/metaworld-button-press/teacher \\
        --pieces --out benchmarks/results/cold-plan-button-press.json
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from scipy.special import erf

sys.path.insert(0, str(Path(__file__).resolve().parent))
from distill_default import write_result
from fodmp_cli.models.numpy_core import _SQRT_HALF, _layer_norm
from fodmp_cli.runtime.fused import FusedOneStepPlan
from fodmp_cli.runtime.policy import Policy
from fodmp_cli.runtime.policy_file import resolve_policy_path
from fodmp_cli.threads import set_threads

EVICT_FLOATS = 16 * 2**20  # 64 MB of float32: more than the L2 and most of this machine's shared L3


def inputs(policy: Policy) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(1, policy.obs_steps, policy.obs_dim))
    return obs, rng.normal(size=(1, policy.dof)) * 0.1, np.zeros((1, policy.dof))


def timed(fn: Callable[[], object], calls: int, evict: np.ndarray | None) -> float:
    """Median microseconds of ``fn``, each call after ``evict`` was written (cold) or right after the last (warm)."""
    times = []
    for i in range(calls):
        if evict is not None:
            evict[:] = i
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1e6)
    return statistics.median(times)


def pieces(policy: Policy, calls: int, evict: np.ndarray) -> tuple[dict[str, float], np.ndarray, np.ndarray]:
    """Median cold microseconds of each step of a fused one-step plan (the first block's LayerNorm pays for
    loading the LayerNorm's code; later ones find it cached), and the last call's ``z`` and plan, by which a test
    checks that these steps are the plan's."""
    fused = policy._planner.fused  # type: ignore[attr-defined]
    if not isinstance(fused, FusedOneStepPlan):
        raise SystemExit("--pieces splits a fused one-step student's plan; this policy has none")
    obs, y0, dy0 = inputs(policy)
    samples: dict[str, list[float]] = {}
    for i in range(calls):
        evict[:] = i
        now = time.perf_counter()

        def lap(name: str) -> None:
            nonlocal now
            t = time.perf_counter()
            samples.setdefault(name, []).append((t - now) * 1e6)
            now = t

        condition = policy._condition(obs, y0, dy0)
        lap("condition checks")
        noise = torch.randn((1, *fused.noise_shape), generator=policy.generator)
        lap("noise draw (torch.randn)")
        z = np.concatenate([noise.numpy().reshape(1, -1), condition], axis=1, dtype=np.float32)
        lap("concatenation")
        both = z @ fused.z_weight
        both += fused.z_bias
        lap("input product")
        h = both[:, : fused.width]
        for k, (ln_w, ln_b, w1, b1, w2, b2) in enumerate(fused.core.blocks):
            x = _layer_norm(h, ln_w, ln_b, fused.core.eps)
            lap(f"block {k} LayerNorm")
            a = x @ w1
            a += b1
            lap(f"block {k} first product")
            g = erf(a * _SQRT_HALF)
            g += 1.0
            g *= a
            g *= 0.5
            lap(f"block {k} GELU")
            h = h + g @ w2
            h += b2
            lap(f"block {k} second product")
        h = _layer_norm(h, *fused.core.out_norm, fused.core.eps)
        lap("output LayerNorm")
        out = h @ fused.head_weight
        out += both[:, fused.width :]
        lap("head product")
    return {name: statistics.median(values) for name, values in samples.items()}, z, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("policies", nargs="+", help="run directories or policy files")
    parser.add_argument("--calls", type=int, default=200, help="plans per measurement (median)")
    parser.add_argument("--pieces", action="store_true", help="also split the first policy's cold plan")
    parser.add_argument("--out", type=Path, help="write the figures here as JSON")
    args = parser.parse_args()
    set_threads(1)
    evict = np.zeros(EVICT_FLOATS, dtype=np.float32)
    result: dict = {"benchmark": "cold_plan", "calls": args.calls, "evict_bytes": evict.nbytes, "policies": {}}
    for target in args.policies:
        policy = Policy.from_file(resolve_policy_path(Path(target)), seed=0)
        obs, y0, dy0 = inputs(policy)
        plan = lambda p=policy, o=obs[0], a=y0[0], b=dy0[0]: p.plan(o, a, b)  # noqa: E731
        timed(plan, 10, None)
        warm, cold = timed(plan, args.calls, None), timed(plan, args.calls, evict)
        weights = policy_weight_bytes(policy)
        result["policies"][target] = {"planner": policy.planner, "warm_us": warm, "cold_us": cold, "weights": weights}
        figures = f"warm {warm:.0f} us, cold {cold:.0f} us, weights {weights / 1e6:.1f} MB"
        print(f"{target}: {policy.planner} planner, {figures}")
    if args.pieces:
        split, _, _ = pieces(Policy.from_file(resolve_policy_path(Path(args.policies[0])), seed=0), args.calls, evict)
        result["pieces_cold_us"] = split
        for name, us in split.items():
            print(f"  {name:26s} {us:7.1f} us")
        print(f"  {'sum':26s} {sum(split.values()):7.1f} us")
    if args.out:
        write_result(args.out, result)


def policy_weight_bytes(policy: Policy) -> int:
    """Bytes of float32 weights a fused plan reads (0 for the torch planner, whose weights are the model's)."""
    fused = getattr(policy._planner, "fused", None)
    if fused is None:
        return 0
    seen: dict[int, int] = {}

    def visit(value: object) -> None:
        if isinstance(value, np.ndarray):
            seen[id(value)] = value.nbytes
        elif isinstance(value, (list, tuple)):
            for item in value:
                visit(item)
        elif isinstance(value, dict):
            for item in value.values():
                visit(item)
        elif hasattr(value, "__dict__"):
            for item in vars(value).values():
                visit(item)

    visit(fused)
    return sum(seen.values())


if __name__ == "__main__":
    main()
