"""``fodmp serve`` as a process: it shuts down cleanly on SIGTERM and SIGINT with a client connected, and
a robot rides out a server that is SIGKILLed and comes back on the same endpoint."""

from __future__ import annotations

import json
import signal
import threading
from pathlib import Path

import numpy as np
import pytest
from serve_support import RECIPE, ServeProcess, client_session, free_port, get_all, tiny_student, wait_for

from fodmp_cli import registry
from fodmp_cli.artifacts import file_sha256
from fodmp_cli.recipe import load_recipe
from fodmp_cli.runtime.policy import Policy
from fodmp_cli.serve import wire
from fodmp_cli.serve.robot import Robot, RobotSettings
from fodmp_cli.serve.server import PolicyServer
from fodmp_cli.serve.zenoh_config import ZenohSettings


@pytest.fixture(scope="module")
def student(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_student(tmp_path_factory)


def plan_once(session: object, key: str = "fodmp/policy") -> wire.PlanReply | wire.ErrorReply:
    request = wire.PlanRequest(1, 0.0, np.zeros((2, 39), np.float32), np.zeros(4, np.float32), np.zeros(4, np.float32))
    replies = get_all(session, f"{key}/plan", wire.encode_plan_request(request))
    assert len(replies) == 1, replies
    return wire.decode_reply(replies[0][1])


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_serve_exits_promptly_and_cleanly_on_a_signal(student: Path, sig: signal.Signals) -> None:
    server = ServeProcess(student, free_port(), "--json")
    try:
        server.wait_ready()
        with client_session(server.endpoint) as session:
            assert isinstance(plan_once(session), wire.PlanReply)
            assert len(list(session.liveliness().get("fodmp/policy/alive", timeout=2.0))) == 1
            server.proc.send_signal(sig)
            assert server.proc.wait(timeout=10) == 0  # "promptly": a hang fails here instead of passing slowly
            assert server.proc.stdout is not None
            summary = json.loads(server.proc.stdout.read())
            assert summary["stopped_by"] == sig.name and summary["plans"] >= 1 and summary["errors"] == {}
            # The token went with the session: nothing answers any more.
            assert wait_for(lambda: not list(session.liveliness().get("fodmp/policy/alive", timeout=0.5)), 5)
            assert get_all(session, "fodmp/policy/info", timeout=0.5) == []
    finally:
        server.stop()
    assert any(f"stopped by {sig.name}" in line for line in server.stderr_lines)


def test_serve_refuses_bad_flags_before_loading(student: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from fodmp_cli.cli import main

    assert main(["serve", str(student)]) == 2
    assert "--zenoh: required" in capsys.readouterr().err
    assert main(["serve", str(student), "--zenoh", "--listen", "127.0.0.1:7447"]) == 2
    assert "expected PROTOCOL/ADDRESS:PORT" in capsys.readouterr().err
    assert main(["serve", str(student), "--zenoh", "--key", "fodmp/*"]) == 2
    assert "no wildcards" in capsys.readouterr().err
    assert main(["serve", str(student.parent / "missing.safetensors"), "--zenoh"]) == 2
    assert "no such run directory or model file" in capsys.readouterr().err


def test_robot_holds_through_a_killed_server_and_resumes_when_it_returns(student: Path) -> None:
    port = free_port()
    first = ServeProcess(student, port)
    first.wait_ready()
    recipe = load_recipe(RECIPE)
    plugin = registry.load_env(recipe.env.name)(recipe.env_config)
    lines: list[str] = []
    robot = Robot(
        plugin,
        recipe.env.name,
        recipe.env_config.model_dump(mode="json"),
        ZenohSettings("peer", (), (first.endpoint,)),
        RobotSettings(episodes=3, seed=1_000_020, realtime_factor=1.0),
        log=lines.append,
    )
    restarted: list[PolicyServer] = []

    def kill_and_restart() -> None:
        # Kill mid-episode, once plans are flowing, then bring a server back on the same endpoint.
        wait_for(lambda: robot.stats.plans_used >= 3, 30, interval=0.01)
        first.proc.send_signal(signal.SIGKILL)
        first.proc.wait(timeout=10)
        # Stay down until the robot has run out of plan and holds (its trace shows a held tick).
        wait_for(lambda: None in robot.executor.trace.sources, 10, interval=0.01)
        server = PolicyServer(
            Policy.from_file(student),
            student,
            file_sha256(student),
            ZenohSettings("peer", (first.endpoint,)),
            log=lambda line: None,
        )
        restarted.append(server.start())

    helper = threading.Thread(target=kill_and_restart)
    helper.start()
    try:
        report = robot.run()
    finally:
        helper.join(timeout=60)
        first.stop()
        for server in restarted:
            server.close()
    assert restarted, "the helper thread did not restart the server"
    assert report["server_outages"] >= 1 and report["outage_seconds"] > 0
    assert report["plans"]["no_reply"] >= 1
    # First episode: plans, then holds after the kill; the robot never stopped stepping.
    first_episode = robot.traces[0].sources
    killed_at = next(i for i, s in enumerate(first_episode) if s is None)
    assert killed_at > 0 and report["per_episode"][0]["held_ticks"] > 0
    assert report["episodes"] == 3 and report["ticks"]["total"] == sum(report["episode_steps"])
    # Later episodes got plans from the restarted server.
    assert report["per_episode"][-1]["plans_used"] > 0
    assert any("answered again" in line for line in lines) and any("no plan from" in line for line in lines)
