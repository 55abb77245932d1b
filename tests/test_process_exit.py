"""``exit_process``: a torchrun worker leaves without interpreter finalization, any other process as usual."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

SCRIPT = (
    "import atexit, sys\n"
    "from fodmp_cli.process_exit import exit_process\n"
    "atexit.register(lambda: print('finalized', flush=True))\n"
    "print('written', end=' ')\n"  # unflushed: exit_process must flush it even where it skips finalization
    "exit_process(3)\n"
)


@pytest.mark.parametrize(("world_size", "finalized"), [(None, True), ("1", True), ("2", False)])
def test_exit_code_kept_and_finalization_skipped_only_in_a_data_parallel_worker(
    world_size: str | None, finalized: bool
) -> None:
    env = {k: v for k, v in os.environ.items() if k != "WORLD_SIZE"}
    if world_size is not None:
        env["WORLD_SIZE"] = world_size
    proc = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 3
    assert proc.stdout.startswith("written")
    assert ("finalized" in proc.stdout) is finalized
