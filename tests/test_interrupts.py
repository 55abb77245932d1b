"""Ctrl-C or SIGTERM during ``fodmp train-teacher``: a message naming the step and the intact checkpoint, --resume
continues from it, the shell's exit code for the signal."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from fodmp_cli.interrupts import Interrupted, sigterm_interrupts
from fodmp_cli.recipe import load_recipe
from fodmp_cli.stages.collect import collect
from fodmp_cli.train.checkpoint import CheckpointStore

TOY_PLUGIN = Path(__file__).resolve().parent / "fixtures" / "toy_env_plugin"
FODMP = str(Path(sys.executable).with_name("fodmp"))


@pytest.fixture(scope="module")
def toy_recipe(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A toy-env recipe with a collected dataset and a teacher that would train far longer than the test waits."""
    root = tmp_path_factory.mktemp("interrupt")
    sys.path.insert(0, str(TOY_PLUGIN))
    try:
        recipe = {
            "name": "toy",
            "env": {"name": "toyreach"},
            "decoder": {"name": "chunk"},
            "data": {"path": str(root / "toy.zarr"), "episodes": 3, "val_fraction": 0.34},
            "horizon": {"obs": 1, "pred": 4, "act": 2},
            "teacher": {
                "run_dir": str(root / "teacher"),
                "steps": 100_000,
                "batch_size": 8,
                "checkpoint_every": 5,
                "network": {"width": 16, "depth": 1},
            },
        }
        path = root / "toy.yaml"
        path.write_text(yaml.safe_dump(recipe))
        collect(load_recipe(path), quiet=True)
    finally:
        sys.path.remove(str(TOY_PLUGIN))
    return path


def _train_until_a_checkpoint(recipe: Path, run_dir: Path, *extra: str, after: int = -1) -> subprocess.Popen[str]:
    """``fodmp train-teacher`` running in the background once it has committed a checkpoint beyond step ``after``."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TOY_PLUGIN), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen(
        [FODMP, "train-teacher", str(recipe), "--out", str(run_dir), "--device", "cpu", *extra],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # A shell's background job inherits SIGINT ignored, and Python then installs no KeyboardInterrupt handler:
        # give the child the default a terminal's Ctrl-C meets, whatever started the test run.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    store = CheckpointStore(run_dir / "checkpoints")
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None and (store.pointer_step() or -1) <= after:
        time.sleep(0.05)
    assert proc.poll() is None, f"training ended before it could be interrupted: {proc.communicate()}"
    assert (store.pointer_step() or -1) > after, "no new checkpoint within 120 s"
    return proc


def _check_stopped(proc: subprocess.Popen[str], run_dir: Path, signum: int) -> int:
    """The interrupted run's exit code, message and checkpoint; returns the checkpoint's step."""
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signum, err
    assert out == ""  # nothing half-done on stdout
    assert "Traceback" not in err
    store = CheckpointStore(run_dir / "checkpoints")
    committed = store.pointer_step()
    assert committed is not None and committed % 5 == 0
    checkpoint, notes = store.latest()
    assert checkpoint is not None and checkpoint.step == committed and not notes  # complete and verified
    message = err.strip().splitlines()[-1]
    assert message.startswith("interrupted: train-teacher stopped at step "), message
    assert f"by {signal.Signals(signum).name}" in message
    assert int(message.split("stopped at step ")[1].split()[0]) >= committed
    assert f"last complete checkpoint, step {committed} ({store.meta_path(committed)}), is intact" in message
    assert "--resume" in message
    return committed


def test_an_interrupted_training_says_where_it_stopped_and_resume_continues(toy_recipe: Path, tmp_path: Path) -> None:
    run_dir = tmp_path / "teacher"
    proc = _train_until_a_checkpoint(toy_recipe, run_dir)
    proc.send_signal(signal.SIGTERM)
    committed = _check_stopped(proc, run_dir, signal.SIGTERM)

    resumed = _train_until_a_checkpoint(toy_recipe, run_dir, "--resume", after=committed)
    resumed.send_signal(signal.SIGINT)
    assert _check_stopped(resumed, run_dir, signal.SIGINT) > committed


def test_sigterm_raises_an_interrupt_only_inside_the_block() -> None:
    with pytest.raises(Interrupted) as caught, sigterm_interrupts():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)  # the handler runs at the next bytecode; this never completes
    assert caught.value.signal_name == "SIGTERM" and caught.value.exit_code == 143
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


def test_a_handler_someone_installed_stays_in_force() -> None:
    seen = []
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: seen.append(signum))
    try:
        with sigterm_interrupts():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.01)
        assert seen == [signal.SIGTERM]
    finally:
        signal.signal(signal.SIGTERM, previous)


def test_the_cli_reports_an_interrupt_message_and_the_signals_exit_code(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from fodmp_cli import cli

    def stopped(*args: object, **kwargs: object) -> None:
        raise Interrupted("teacher stopped at step 7", signal.SIGTERM)

    monkeypatch.setattr("fodmp_cli.stages.teacher.train_teacher", stopped)
    assert cli.main(["train-teacher", "recipes/metaworld-reach-tiny.yaml", "--quiet"]) == 143
    assert capsys.readouterr().err.strip() == "interrupted: teacher stopped at step 7"
