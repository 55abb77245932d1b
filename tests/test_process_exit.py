"""``exit_process``: a process that trained data-parallel leaves without interpreter finalization, others as usual."""

from __future__ import annotations

import subprocess
import sys

import pytest

SCRIPT = (
    "import atexit, sys\n"
    "from fodmp_cli.process_exit import exit_process, mark_process_group_used\n"
    "atexit.register(lambda: print('finalized', flush=True))\n"
    "print('written', end=' ')\n"  # unflushed: exit_process must flush it even where it skips finalization
    "if sys.argv[1] == 'ddp': mark_process_group_used()\n"
    "exit_process(3)\n"
)


@pytest.mark.parametrize(("mode", "finalized"), [("plain", True), ("ddp", False)])
def test_exit_code_kept_and_finalization_skipped_only_after_data_parallel_training(mode: str, finalized: bool) -> None:
    proc = subprocess.run([sys.executable, "-c", SCRIPT, mode], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 3
    assert proc.stdout.startswith("written")
    assert ("finalized" in proc.stdout) is finalized
