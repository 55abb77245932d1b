"""A soak of malformed requests (benchmarks/serve_soak.py: ``fodmp serve`` in a subprocess, loopback, bounded in
rounds): every request answered, the node alive at the end, and its resident memory flat once warm."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from serve_support import REPO, tiny_student

#: resident memory a warm node may still gain over the soak's later rounds (allocator noise, not per-request growth)
FLAT_MIB = 16.0


@pytest.mark.slow
def test_memory_stays_flat_under_a_stream_of_malformed_requests(
    tmp_path_factory: pytest.TempPathFactory, tmp_path: Path
) -> None:
    out = tmp_path / "soak.json"
    model = tiny_student(tmp_path_factory)
    command = [sys.executable, str(REPO / "benchmarks" / "serve_soak.py"), "--model", str(model), "--out", str(out)]
    subprocess.run([*command, "--rounds", "6", "--per-round", "300"], check=True, timeout=600, capture_output=True)
    result = json.loads(out.read_text())
    assert result["unanswered"] == 0 and result["node_alive"], result
    assert result["requests"] >= 6 * 300 and {"bad_header", "non_finite_plan", "too_large", "plan"} <= set(
        result["codes"]
    )
    assert result["growth_after_warmup_mib"] <= FLAT_MIB, result["rss_mib_per_round"]
