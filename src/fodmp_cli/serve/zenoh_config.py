"""Flags and recipe ``serve:`` sections -> a ``zenoh.Config`` (zenoh 1.10 keys), checked before opening.

Defaults are chosen for a robot network you control: multicast scouting off (peers are named by
explicit endpoints), loopback listen endpoint, and, when TLS is on, TLS as the only link protocol so no
plaintext link can be opened next to it. A ``--zenoh-config`` file is loaded first; flags given on the
command line override its values, and with a file the file's own scouting settings are kept.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import zenoh

from fodmp_cli.errors import StageError, UserError

if TYPE_CHECKING:
    import zenoh

    from fodmp_cli.recipe import TlsSection

Role = Literal["server", "client"]
MODES = ("peer", "client", "router")
PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "unixpipe", "serial", "vsock")
PLAINTEXT = ("tcp", "udp", "ws", "unixsock-stream", "unixpipe", "serial", "vsock")
DEFAULT_KEY = "fodmp/policy"
DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
DEFAULT_TLS_LISTEN = "tls/127.0.0.1:7447"
#: how a robot retries a lost link (zenoh's default starts at 1 s and backs off to 4 s)
CLIENT_CONNECT_RETRY = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}


@dataclass(frozen=True)
class TlsSettings:
    """Certificates in PEM files. A server presents ``certificate``/``private_key`` and, with ``mutual``,
    checks clients against ``root_ca``; a client checks the server against ``root_ca`` and, with
    ``mutual``, presents its own ``certificate``/``private_key``."""

    root_ca: Path | None = None
    certificate: Path | None = None
    private_key: Path | None = None
    mutual: bool = False


@dataclass(frozen=True)
class ZenohSettings:
    #: None: the config file's mode, else peer
    mode: str | None = None
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    tls: TlsSettings | None = None
    config_file: Path | None = None


def check_key_prefix(key: str) -> str:
    """A key prefix like ``fodmp/policy``: no wildcards, no empty chunks, no leading/trailing slash."""
    chunks = key.split("/")
    if not key or any(not c for c in chunks) or any(ch in key for ch in "*$?#"):
        raise UserError(
            f"--key {key!r}: expected a zenoh key prefix like 'fodmp/policy' (no wildcards, no empty parts)"
        )
    return key


def check_endpoint(endpoint: str, flag: str) -> str:
    proto, sep, address = endpoint.partition("/")
    if not sep or not address or proto not in PROTOCOLS:
        raise UserError(
            f"{flag} {endpoint!r}: expected PROTOCOL/ADDRESS:PORT such as tcp/127.0.0.1:7447 or tls/host:7447 "
            f"(protocols: {', '.join(PROTOCOLS)})"
        )
    return endpoint


def tls_from_flags(
    root_ca: Path | None,
    certificate: Path | None,
    private_key: Path | None,
    mutual: bool,
    section: TlsSection | None = None,
) -> TlsSettings | None:
    """TLS settings from flags, falling back per field to a recipe's ``serve.tls`` when it is enabled."""
    enabled_in_recipe = section is not None and section.enabled
    given = root_ca or certificate or private_key or mutual
    if not given and not enabled_in_recipe:
        return None

    def pick(flag_value: Path | None, recipe_value: str | None) -> Path | None:
        if flag_value is not None:
            return flag_value
        return Path(recipe_value) if enabled_in_recipe and recipe_value else None

    return TlsSettings(
        root_ca=pick(root_ca, section.root_ca if section else None),
        certificate=pick(certificate, section.certificate if section else None),
        private_key=pick(private_key, section.private_key if section else None),
        mutual=mutual or bool(enabled_in_recipe and section is not None and section.mutual),
    )


def _check_tls(tls: TlsSettings, role: Role) -> dict[str, object]:
    """The ``transport/link/tls`` block for ``role``; every missing or unreadable file is named."""
    names = {"root_ca": "--tls-root-ca", "certificate": "--tls-cert", "private_key": "--tls-key"}
    if role == "server":
        needed = {"certificate": "a TLS server presents a certificate", "private_key": "a TLS server needs its key"}
        if tls.mutual:
            needed["root_ca"] = "with mutual TLS the server checks client certificates against this CA"
    else:
        needed = {"root_ca": "a TLS client checks the server's certificate against this CA"}
        if tls.mutual:
            needed["certificate"] = "with mutual TLS the client presents a certificate"
            needed["private_key"] = "with mutual TLS the client needs its key"
    for attr, why in needed.items():
        if getattr(tls, attr) is None:
            raise UserError(f"{names[attr]}: required ({why})")
    for attr in names:
        path = getattr(tls, attr)
        if path is not None and not Path(path).is_file():
            raise UserError(f"{names[attr]} {path}: file not found")
    block: dict[str, object] = {"enable_mtls": tls.mutual}
    if tls.root_ca is not None:
        block["root_ca_certificate"] = str(tls.root_ca)
    side = "listen" if role == "server" else "connect"
    if tls.certificate is not None:
        block[f"{side}_certificate"] = str(tls.certificate)
    if tls.private_key is not None:
        block[f"{side}_private_key"] = str(tls.private_key)
    return block


def build_config(settings: ZenohSettings, role: Role) -> zenoh.Config:
    """A checked ``zenoh.Config`` for a policy node (``server``) or a robot (``client``)."""

    if settings.mode is not None and settings.mode not in MODES:
        raise UserError(f"--mode {settings.mode!r}: expected one of {', '.join(MODES)}")
    for endpoint in settings.listen:
        check_endpoint(endpoint, "--listen")
    for endpoint in settings.connect:
        check_endpoint(endpoint, "--connect")
    if settings.tls is not None:
        plain = [e for e in (*settings.listen, *settings.connect) if e.partition("/")[0] in PLAINTEXT]
        if plain:
            raise UserError(
                f"TLS is on but {plain[0]!r} is a plaintext endpoint; use tls/ADDRESS:PORT (e.g. {DEFAULT_TLS_LISTEN})"
            )
    if settings.config_file is not None:
        path = Path(settings.config_file)
        if not path.is_file():
            raise UserError(f"--zenoh-config {path}: file not found")
        try:
            config = zenoh.Config.from_file(str(path))
        except Exception as exc:  # zenoh raises ZError with the parser's message
            raise UserError(f"--zenoh-config {path}: not a valid zenoh configuration ({exc})") from None
    else:
        config = zenoh.Config()
        # Explicit endpoints only: multicast scouting would make peers find (and talk to) anything on the LAN.
        config.insert_json5("scouting/multicast/enabled", "false")
        if role == "client":
            # A robot dials out; it opens no listening port unless asked to, and redials a lost server quickly.
            config.insert_json5("connect/retry", json.dumps(CLIENT_CONNECT_RETRY))
            if not settings.listen:
                config.insert_json5("listen/endpoints", "[]")
    if settings.mode is not None or settings.config_file is None:
        config.insert_json5("mode", json.dumps(settings.mode or "peer"))
    if settings.listen:
        config.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
    if settings.connect:
        config.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    if settings.tls is not None:
        config.insert_json5("transport/link/tls", json.dumps(_check_tls(settings.tls, role)))
        config.insert_json5("transport/link/protocols", '["tls"]')
    return config


#: where zenoh's errors say which of its Rust sources raised them: " at /root/.cargo/.../unicast.rs:338."
_RUST_SOURCE = re.compile(r"\s*at [^\s\]]+\.rs:\d+\.?")


def zenoh_reason(error: Exception) -> str:
    """zenoh's error message without the source locations it appends to every cause."""
    return _RUST_SOURCE.sub("", str(error)).strip()


def open_session(settings: ZenohSettings, role: Role) -> zenoh.Session:
    """``zenoh.open`` with a message naming the endpoints when it fails (port taken, bad certificate ...)."""

    config = build_config(settings, role)
    try:
        return zenoh.open(config)
    except Exception as exc:  # zenoh.ZError: the message is all the information it gives
        where = ", ".join(settings.listen or settings.connect) or "the configured endpoints"
        reason = zenoh_reason(exc)
        if "Address already in use" in reason:
            reason = "the address is already in use: another process listens there (stop it, or choose another port)"
        raise StageError(f"cannot open a zenoh session ({settings.mode or 'peer'}, {where}): {reason}") from None
