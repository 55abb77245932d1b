"""TLS for the policy node: certificates made at test time with openssl; only a robot holding a certificate
from the right CA gets plans. Plus the zenoh config built from flags and recipe sections."""

from __future__ import annotations

import json
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from serve_support import free_port, get_all, tiny_student

from fodmp_cli.artifacts import file_sha256
from fodmp_cli.errors import UserError
from fodmp_cli.recipe import TlsSection
from fodmp_cli.runtime.policy import Policy
from fodmp_cli.serve import wire
from fodmp_cli.serve.server import PolicyServer
from fodmp_cli.serve.zenoh_config import TlsSettings, ZenohSettings, build_config, tls_from_flags

KEY = "test/tls"
pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")


def openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def make_ca(directory: Path, name: str) -> None:
    openssl(
        "req",
        "-x509",
        "-newkey",
        "ec",
        "-pkeyopt",
        "ec_paramgen_curve:prime256v1",
        "-nodes",
        "-keyout",
        f"{name}.key",
        "-out",
        f"{name}.pem",
        "-days",
        "2",
        "-subj",
        f"/CN={name}",
        cwd=directory,
    )


def make_leaf(directory: Path, name: str, ca: str, san: str, usage: str) -> None:
    openssl(
        "req",
        "-newkey",
        "ec",
        "-pkeyopt",
        "ec_paramgen_curve:prime256v1",
        "-nodes",
        "-keyout",
        f"{name}.key",
        "-out",
        f"{name}.csr",
        "-subj",
        f"/CN={name}",
        cwd=directory,
    )
    extensions = f"subjectAltName={san}\nextendedKeyUsage={usage}\nbasicConstraints=CA:FALSE\n"
    (directory / f"{name}.ext").write_text(extensions)
    openssl(
        "x509",
        "-req",
        "-in",
        f"{name}.csr",
        "-CA",
        f"{ca}.pem",
        "-CAkey",
        f"{ca}.key",
        "-CAcreateserial",
        "-out",
        f"{name}.pem",
        "-days",
        "2",
        "-extfile",
        f"{name}.ext",
        cwd=directory,
    )


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    directory = tmp_path_factory.mktemp("certs")
    make_ca(directory, "ca")
    make_ca(directory, "rogue")
    make_leaf(directory, "server", "ca", "DNS:localhost,IP:127.0.0.1", "serverAuth")
    make_leaf(directory, "robot", "ca", "DNS:robot", "clientAuth")
    make_leaf(directory, "intruder", "rogue", "DNS:robot", "clientAuth")
    return directory


@pytest.fixture(scope="module")
def tls_endpoint(certs: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    student = tiny_student(tmp_path_factory)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    tls = TlsSettings(certs / "ca.pem", certs / "server.pem", certs / "server.key", mutual=True)
    server = PolicyServer(
        Policy.from_file(student),
        student,
        file_sha256(student),
        ZenohSettings("peer", (endpoint,), (), tls),
        key=KEY,
        log=lambda line: None,
    )
    with server:
        yield endpoint


def plans_received(endpoint: str, tls: TlsSettings | None) -> list[str]:
    """Reply kinds to one plan request from a robot configured with ``tls`` (plaintext when None)."""
    if tls is None:  # a plaintext robot dialling the TLS port
        endpoint = endpoint.replace("tls/", "tcp/")
    session = zenoh.open(build_config(ZenohSettings("peer", (), (endpoint,), tls), "client"))
    try:
        request = wire.PlanRequest("tls", 0.0, np.zeros((2, 39), np.float32), np.zeros(4), np.zeros(4))
        replies = get_all(session, f"{KEY}/plan", wire.encode_plan_request(request), timeout=2.0)
        return [kind if kind == "err" else type(wire.decode_reply(data)).__name__ for kind, data in replies]
    finally:
        session.close()


def test_only_a_robot_with_a_certificate_from_the_right_ca_gets_plans(tls_endpoint: str, certs: Path) -> None:
    good = TlsSettings(certs / "ca.pem", certs / "robot.pem", certs / "robot.key", mutual=True)
    assert plans_received(tls_endpoint, good) == ["PlanReply"]
    assert plans_received(tls_endpoint, TlsSettings(certs / "ca.pem")) == []  # no client certificate
    intruder = TlsSettings(certs / "ca.pem", certs / "intruder.pem", certs / "intruder.key", mutual=True)
    assert plans_received(tls_endpoint, intruder) == []  # certificate from another CA
    distrustful = TlsSettings(certs / "rogue.pem", certs / "robot.pem", certs / "robot.key", mutual=True)
    assert plans_received(tls_endpoint, distrustful) == []  # does not trust the server's CA
    assert plans_received(tls_endpoint, None) == []  # plaintext


def test_tls_flags_become_the_zenoh_tls_block(certs: Path) -> None:
    tls = TlsSettings(certs / "ca.pem", certs / "server.pem", certs / "server.key", mutual=True)
    server = build_config(ZenohSettings("peer", ("tls/127.0.0.1:7447",), (), tls), "server")
    block = json.loads(server.get_json("transport/link/tls"))
    assert block["root_ca_certificate"] == str(certs / "ca.pem") and block["enable_mtls"] is True
    assert block["listen_certificate"] == str(certs / "server.pem")
    assert block["listen_private_key"] == str(certs / "server.key")
    assert json.loads(server.get_json("transport/link/protocols")) == ["tls"]
    assert json.loads(server.get_json("scouting/multicast/enabled")) is False
    client = build_config(ZenohSettings("peer", (), ("tls/127.0.0.1:7447",), tls), "client")
    block = json.loads(client.get_json("transport/link/tls"))
    assert block["connect_certificate"] == str(certs / "server.pem") and block["listen_certificate"] is None
    assert json.loads(client.get_json("listen/endpoints")) == []


def test_recipe_tls_section_fills_what_flags_leave_out(certs: Path) -> None:
    section = TlsSection(enabled=True, root_ca=str(certs / "ca.pem"), certificate="r.pem", private_key="r.key")
    tls = tls_from_flags(None, certs / "robot.pem", certs / "robot.key", True, section)
    assert tls == TlsSettings(certs / "ca.pem", certs / "robot.pem", certs / "robot.key", True)
    assert tls_from_flags(None, None, None, False, TlsSection()) is None


@pytest.mark.parametrize(
    ("settings", "role", "message"),
    [
        (ZenohSettings("peer", ("tcp/127.0.0.1:1",), (), TlsSettings()), "server", "plaintext endpoint"),
        (ZenohSettings("peer", ("tls/127.0.0.1:1",), (), TlsSettings()), "server", "--tls-cert: required"),
        (ZenohSettings("peer", (), ("tls/127.0.0.1:1",), TlsSettings()), "client", "--tls-root-ca: required"),
        (ZenohSettings("peer", (), ("tls/h:1",), TlsSettings(Path("/nope/ca.pem"))), "client", "file not found"),
        (ZenohSettings("mesh"), "server", "--mode 'mesh'"),
        (ZenohSettings("peer", ("localhost:7447",)), "server", "expected PROTOCOL/ADDRESS:PORT"),
        (ZenohSettings(config_file=Path("/nope.json5")), "server", "--zenoh-config /nope.json5: file not found"),
    ],
)
def test_config_mistakes_are_named(settings: ZenohSettings, role: Any, message: str) -> None:
    with pytest.raises(UserError, match=message.replace("(", r"\(")):
        build_config(settings, role)


def test_a_zenoh_config_file_is_loaded_then_flags_override(tmp_path: Path) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_text('{ mode: "client", connect: { endpoints: ["tcp/10.0.0.1:7447"] }, /* comment */ }')
    config = build_config(ZenohSettings("peer", (), ("tcp/127.0.0.1:9",), config_file=path), "client")
    assert json.loads(config.get_json("mode")) == "peer"
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/127.0.0.1:9"]
    assert json.loads(build_config(ZenohSettings(config_file=path), "client").get_json("mode")) == "client"
    path.write_text("{ mode: ")
    with pytest.raises(UserError, match="not a valid zenoh configuration"):
        build_config(ZenohSettings(config_file=path), "client")
