"""Safetensors files fodmp writes are byte-for-byte reproducible: a stage keyed by a file's digest must not re-run
because a save put the same metadata in another order."""

from __future__ import annotations

from pathlib import Path

import torch
from safetensors import safe_open

from fodmp_cli.artifacts import atomic_save_safetensors, canonical_safetensors_header, file_sha256


def test_the_same_tensors_and_metadata_give_the_same_bytes(tmp_path: Path) -> None:
    tensors = {"b.weight": torch.arange(6.0).reshape(2, 3), "a.bias": torch.ones(3, dtype=torch.float64)}
    metadata = {f"key{i}": f"value {i}" for i in range(12)}  # enough keys that a hash map's order would vary
    digests = set()
    for i in range(20):
        path = tmp_path / f"m{i}.safetensors"
        atomic_save_safetensors(path, tensors, metadata=dict(reversed(metadata.items())) if i % 2 else metadata)
        digests.add(file_sha256(path))
    assert len(digests) == 1
    with safe_open(str(path), framework="pt") as fh:
        assert fh.metadata() == metadata
        assert torch.equal(fh.get_tensor("b.weight"), tensors["b.weight"])
        assert torch.equal(fh.get_tensor("a.bias"), tensors["a.bias"])


def test_a_header_is_rewritten_in_place_with_its_length_kept() -> None:
    from safetensors.torch import save

    data = save({"x": torch.zeros(2)}, metadata={"z": "1", "a": "2"})
    canonical = canonical_safetensors_header(data)
    assert len(canonical) == len(data) and canonical[:8] == data[:8] and canonical[-8:] == data[-8:]
    assert canonical.index(b'"a"') < canonical.index(b'"z"')
