"""Episode seeds for ``fodmp collect``: a fixed function of the recipe seed and the attempt index.

Attempt ``i`` (0, 1, 2, ...) of a recipe with seed ``s`` resets the env with
``episode_seed(s, i) = (b + a * i) mod 999_983``, where ``a`` in ``[1, 999_982]`` and ``b`` in
``[0, 999_982]`` are the first two words of ``numpy.random.SeedSequence(s).generate_state(2)``.

Why this scheme:

* it depends only on ``(s, i)``, so a dataset does not depend on the number of workers, and a resumed
  collection continues the very same sequence;
* 999_983 is prime and ``a`` is non-zero, so ``i -> seed`` is a permutation of ``[0, 999_983)``: no two
  attempts of one collection share a seed (no duplicate episodes) for up to 999_983 attempts;
* every seed is below 1_000_000, the default first eval seed (``eval.seed``), so collection seeds and
  evaluation seeds stay disjoint by construction;
* different recipe seeds give unrelated-looking sequences (``a``, ``b`` come from a hash of ``s``),
  unlike ``s + i``, where seeds 0 and 1 would share all but one episode.
"""

from __future__ import annotations

import numpy as np

#: the largest prime below 1_000_000: seeds live in [0, SEED_MODULUS)
SEED_MODULUS = 999_983
#: recorded in dataset attributes so a reader knows how seeds were derived
SEED_SCHEME = "affine-mod-999983/v1"


def _coefficients(recipe_seed: int) -> tuple[int, int]:
    if recipe_seed < 0:
        raise ValueError(f"recipe seed must be >= 0, got {recipe_seed}")
    words = np.random.SeedSequence(recipe_seed).generate_state(2, dtype=np.uint32)
    return 1 + int(words[0]) % (SEED_MODULUS - 1), int(words[1]) % SEED_MODULUS


def episode_seed(recipe_seed: int, attempt: int) -> int:
    """The env reset seed of attempt ``attempt`` (0-based) of a collection with ``recipe_seed``."""
    if not 0 <= attempt < SEED_MODULUS:
        raise ValueError(f"attempt index must be in [0, {SEED_MODULUS}), got {attempt}")
    a, b = _coefficients(recipe_seed)
    return (b + a * attempt) % SEED_MODULUS
