"""The shipped contract checkers (``fodmp_cli.api.check_decoder`` / ``check_env_plugin``): every registered plugin
passes them, third-party plugins in tests/fixtures pass them as installed distributions, and broken plugins fail
them with messages that name what broke."""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch

from fodmp_cli import registry
from fodmp_cli.api import ContractError, check_decoder, check_env_plugin

FIXTURES = Path(__file__).resolve().parent / "fixtures"
THIRD_PARTY = [FIXTURES / "toy_decoder_plugin", FIXTURES / "toy_env_plugin"]


@pytest.fixture
def third_party(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """The fixture distributions on sys.path, found through their entry points as pip-installed ones would be."""
    for root in THIRD_PARTY:
        monkeypatch.syspath_prepend(str(root))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(str(r) for r in THIRD_PARTY))
    importlib.invalidate_caches()
    yield
    for module in ("fodmp_polydecoder", "fodmp_toyenv"):
        sys.modules.pop(module, None)


@pytest.mark.parametrize("name", registry.names("decoder"))
def test_every_registered_decoder_passes_the_checker(name: str) -> None:
    check_decoder(registry.load_decoder(name))


@pytest.mark.parametrize("name", registry.names("env"))
def test_every_registered_env_passes_the_checker(name: str) -> None:
    check_env_plugin(registry.load_env(name))


def test_third_party_plugins_pass_the_checkers(third_party: None) -> None:
    assert "poly" in registry.names("decoder") and "toyreach" in registry.names("env")
    decoder = registry.load_decoder("poly")
    check_decoder(decoder)
    check_decoder(decoder, {"num_weights": 2}, dof=1)
    check_env_plugin(registry.load_env("toyreach"))
    check_env_plugin(registry.load_env("toyreach"), {"action_mode": "absolute"})


def test_a_third_party_decoder_plans_inside_a_denoiser(third_party: None) -> None:
    """The SDK's decoder works where core uses decoders: inside the teacher's denoiser, built by name."""
    from fodmp_cli.models.denoiser import build_denoiser

    model = build_denoiser(
        {
            "decoder": {"name": "poly", "config": {"num_weights": 3}},
            "grid": {"dt": 0.1, "steps": 8},
            "dof": 2,
            "obs_steps": 2,
            "obs_dim": 4,
            "network": {"kind": "mlp", "width": 16, "depth": 1, "sigma_embedding": 8, "dropout": 0.0},
            "precond": {"kind": "mpd", "sigma_data": 0.5},
        }
    )
    obs, y0, dy0 = torch.zeros(1, 2, 4), torch.ones(1, 2), torch.zeros(1, 2)
    sigmas = torch.tensor([1.0, 0.1, 0.0])
    params = model.sample(obs, y0, dy0, sigmas, "euler", torch.Generator().manual_seed(0))
    assert params.shape == (1, 6) and torch.isfinite(model.decode(params, y0, dy0)[0]).all()


def test_a_broken_decoder_fails_with_every_broken_check_named(third_party: None) -> None:
    base = registry.load_decoder("poly")

    class Broken(base):  # type: ignore[misc, valid-type]
        def fit(self, pos: torch.Tensor, y0: torch.Tensor, dy0: torch.Tensor) -> torch.Tensor:
            return torch.zeros(pos.shape[0], self.num_params, dtype=pos.dtype)

        def check_inputs(self, params: torch.Tensor, y0: torch.Tensor, dy0: torch.Tensor) -> None:
            pass  # accepts anything: a wrong shape must be refused by the decoder, not crash somewhere later

    with pytest.raises(ContractError) as caught:
        check_decoder(Broken)
    failures = "\n".join(caught.value.failures)
    assert "fit inverts decode" in failures and "fit is least squares" in failures
    assert "wrong shapes are refused" in failures
    assert "boundary conditions" not in failures and "gradients flow" not in failures


def test_a_decoder_without_its_boundary_conditions_fails(third_party: None) -> None:
    base = registry.load_decoder("poly")

    class Offset(base):  # type: ignore[misc, valid-type]
        def basis_at(self, times: torch.Tensor):  # type: ignore[no-untyped-def]
            basis = super().basis_at(times)
            return type(basis)(**{**basis.__dict__, "pos_y0": basis.pos_y0 + 0.1})

    with pytest.raises(ContractError, match="boundary conditions: has_boundary_conditions is set"):
        check_decoder(Offset)


def test_an_env_that_ignores_its_seed_fails(third_party: None) -> None:
    base = registry.load_env("toyreach")

    class Unseeded(base):  # type: ignore[misc, valid-type]
        def make_env(self, render_mode: str | None = None, **kwargs):  # type: ignore[no-untyped-def]
            env = super().make_env(render_mode, **kwargs)
            reset, rng = env.reset, np.random.default_rng()

            def unseeded_reset(*, seed=None, options=None):  # type: ignore[no-untyped-def]
                obs, info = reset(seed=int(rng.integers(1 << 30)), options=options)
                return obs, info

            env.reset = unseeded_reset
            return env

    with pytest.raises(ContractError, match="seeded resets: two resets with seed 0 gave different records"):
        check_env_plugin(Unseeded)


def test_an_env_whose_records_disagree_with_its_spec_fails(third_party: None) -> None:
    base = registry.load_env("toyreach")

    class Misdeclared(base):  # type: ignore[misc, valid-type]
        def spec(self):  # type: ignore[no-untyped-def]
            spec = super().spec()
            shapes = {k: (v[0] + 1,) for k, v in spec.record_shapes.items()}
            return type(spec)(**{**spec.__dict__, "record_shapes": shapes})

    with pytest.raises(ContractError, match="records match the spec"):
        check_env_plugin(Misdeclared)


def test_a_plugin_whose_config_takes_anything_fails() -> None:
    from pydantic import ConfigDict

    base = registry.load_decoder("chunk")

    class LaxConfig(base.Config):  # type: ignore[misc, name-defined]
        model_config = ConfigDict(extra="allow")

    class Lax(base):  # type: ignore[misc, valid-type]
        Config = LaxConfig

    with pytest.raises(ContractError, match="config refuses unknown keys"):
        check_decoder(Lax)


def test_the_old_contracts_module_still_serves_its_names_and_warns() -> None:
    import importlib
    import sys

    import fodmp_cli.api

    sys.modules.pop("fodmp_cli.api.contracts", None)
    with pytest.warns(DeprecationWarning, match="import the same names from fodmp_cli.api"):
        contracts = importlib.import_module("fodmp_cli.api.contracts")
    for name in contracts.__all__:
        assert getattr(contracts, name) is getattr(fodmp_cli.api, name)
    with pytest.raises(AttributeError, match="no attribute 'Nope'"):
        _ = contracts.Nope
