"""Commands that never touch a model start without importing torch (its import is most of a command's start-up):
checked by what a fresh process has imported, never by time (benchmarks/startup.py times them)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zarr

import fodmp_cli.api

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = """
import json, sys
from fodmp_cli.cli import main
code = main(sys.argv[2:])
heavy = sorted(m for m in ("torch", "matplotlib", "mujoco", "metaworld") if m in sys.modules)
with open(sys.argv[1], "w") as fh:
    json.dump({"code": code, "heavy": heavy}, fh)
"""


def _run(tmp_path: Path, *argv: str) -> dict:
    result = tmp_path / "result.json"
    subprocess.run([sys.executable, "-c", SCRIPT, str(result), *argv], check=True, capture_output=True, timeout=120)
    return json.loads(result.read_text())


def _dp_store(path: Path) -> Path:
    """A two-episode store in Diffusion Policy's layout (no env attributes: nothing to load a plugin for)."""
    root = zarr.open_group(str(path), mode="w", zarr_format=2)
    for key, width in (("state", 5), ("action", 2)):
        root.require_group("data").create_array(key, shape=(7, width), dtype="float32")[:] = np.ones((7, width))
    root.require_group("meta").create_array("episode_ends", shape=(2,), dtype="int64")[:] = [3, 7]
    return path


def test_importing_the_cli_does_not_import_torch() -> None:
    done = subprocess.run(
        [sys.executable, "-c", "import sys, fodmp_cli.cli; print('torch' in sys.modules)"],
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    )
    assert done.stdout.strip() == "False"


@pytest.mark.parametrize(
    "argv", [["--help"], ["plugins"], ["plugins", "--json"], ["report", "--help"], ["eval", "--help"]]
)
def test_light_commands_import_no_torch(tmp_path: Path, argv: list[str]) -> None:
    assert _run(tmp_path, *argv) == {"code": 0, "heavy": []}


def test_dataset_info_imports_no_torch(tmp_path: Path) -> None:
    assert _run(tmp_path, "dataset", "info", str(_dp_store(tmp_path / "dp.zarr"))) == {"code": 0, "heavy": []}


@pytest.mark.parametrize(
    ("recipe", "decoder"),
    [
        ("pusht.yaml", "prodmp"),
        ("pusht-dp.yaml", "chunk"),
        ("catch.yaml", "bspline"),
        ("metaworld-reach-small.yaml", "prodmp"),
    ],
)
def test_validate_imports_no_torch(tmp_path: Path, recipe: str, decoder: str) -> None:
    # the env plugin's own simulator is imported (its Config checks task names against it), torch never
    result = _run(tmp_path, "validate", str(ROOT / "recipes" / recipe), "--set", f"decoder.name={decoder}")
    assert result["code"] == 0 and "torch" not in result["heavy"], result


def test_the_api_without_decoders_imports_no_torch() -> None:
    code = "import sys; from fodmp_cli.api import EnvPlugin, EnvSpec, PluginConfig; print('torch' in sys.modules)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert done.stdout.strip() == "False"


def test_every_api_name_is_importable_and_listed() -> None:
    for name in fodmp_cli.api.__all__:
        assert getattr(fodmp_cli.api, name) is not None
    assert set(fodmp_cli.api.__all__) <= set(dir(fodmp_cli.api))
    with pytest.raises(AttributeError, match="no attribute 'Nope'"):
        _ = fodmp_cli.api.Nope


def test_sizing_networks_on_the_meta_device_imports_no_sympy() -> None:
    # every policy load sizes its networks on the meta device; a random fill there costs 2-3 s of sympy import
    code = """
import sys, torch
from fodmp_cli.models.nets import NetShapes, build_network
shapes = NetShapes(pred_steps=16, dof=2, obs_steps=2, obs_dim=20, num_params=22)
with torch.device("meta"):
    for kind in ("mlp", "transformer"):
        net = build_network(kind, shapes, width=64, depth=2, heads=4, ff_mult=4, dropout=0.0, sigma_embedding=64)
        assert next(net.parameters()).is_meta and net.sigma.freqs.is_meta
        assert kind == "mlp" or net.causal_mask.is_meta
print("sympy" in sys.modules)
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert done.stdout.strip() == "False"
