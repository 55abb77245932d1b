"""``fodmp serve MODEL --zenoh``: the policy node (see :mod:`fodmp_cli.serve.server`).

Also defines the zenoh flags ``fodmp robot`` shares, so both commands spell them the same way.
"""

from __future__ import annotations

import signal
import threading
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from fodmp_cli.commands.options import JsonFlag, QuietFlag, TrustFlag
from fodmp_cli.commands.output import emit
from fodmp_cli.errors import StageError, UserError

ZenohFlag = Annotated[bool, typer.Option("--zenoh", help="talk over zenoh (the only transport; required)")]
KeyFlag = Annotated[
    str | None, typer.Option("--key", metavar="PREFIX", help="key prefix: PREFIX/plan, PREFIX/info, PREFIX/alive")
]
ListenFlag = Annotated[
    list[str] | None, typer.Option("--listen", metavar="EP", help="zenoh endpoint to listen on (repeatable)")
]
ConnectFlag = Annotated[
    list[str] | None, typer.Option("--connect", metavar="EP", help="zenoh endpoint to connect to (repeatable)")
]
ModeFlag = Annotated[str | None, typer.Option("--mode", help="zenoh mode: peer, client or router (default peer)")]
ZenohConfigFlag = Annotated[
    Path | None,
    typer.Option("--zenoh-config", metavar="FILE.json5", help="zenoh config file, loaded before the flags"),
]
TlsRootCaFlag = Annotated[Path | None, typer.Option("--tls-root-ca", metavar="PEM", help="CA certificate (TLS)")]
TlsCertFlag = Annotated[Path | None, typer.Option("--tls-cert", metavar="PEM", help="this side's certificate (TLS)")]
TlsKeyFlag = Annotated[Path | None, typer.Option("--tls-key", metavar="PEM", help="this side's private key (TLS)")]
TlsMutualFlag = Annotated[bool, typer.Option("--tls-mutual", help="mutual TLS: both sides present certificates")]


def require_zenoh(flag: bool) -> None:
    if not flag:
        raise UserError("--zenoh: required (zenoh is the transport fodmp serves and connects over)")


def serve_command(
    model: Annotated[Path, typer.Argument(help="model/policy .safetensors file or run directory", show_default=False)],
    zenoh_flag: ZenohFlag = False,
    key: KeyFlag = None,
    listen: ListenFlag = None,
    connect: ConnectFlag = None,
    mode: ModeFlag = None,
    zenoh_config: ZenohConfigFlag = None,
    tls_root_ca: TlsRootCaFlag = None,
    tls_cert: TlsCertFlag = None,
    tls_key: TlsKeyFlag = None,
    tls_mutual: TlsMutualFlag = False,
    seed: Annotated[
        int, typer.Option("--seed", min=0, max=2**63 - 1, help="noise stream for requests that carry no seed")
    ] = 0,
    threads: Annotated[
        int,
        typer.Option("--threads", min=1, help="planning threads, torch's and BLAS's (1 is fastest at batch 1)"),
    ] = 1,
    max_request_bytes: Annotated[
        int, typer.Option("--max-request-bytes", min=64, help="larger requests are refused (too_large)")
    ] = 1 << 20,
    log_every: Annotated[int, typer.Option("--log-every", min=1, help="one stderr line per N requests")] = 1000,
    trust_unverified: TrustFlag = False,
    quiet: QuietFlag = False,
    as_json: JsonFlag = False,
) -> None:
    """Serve a policy: queryable PREFIX/plan (plans), PREFIX/info (metadata JSON), liveliness PREFIX/alive.

    Runs until SIGINT or SIGTERM, then undeclares everything, closes the session and prints what it served.
    """
    # Imported when the command runs, so starting another command never loads this one's dependencies.
    from fodmp_cli.artifacts import file_sha256
    from fodmp_cli.runtime.policy import Policy
    from fodmp_cli.runtime.policy_file import read_policy_file, resolve_policy_path
    from fodmp_cli.serve.server import PolicyServer
    from fodmp_cli.serve.zenoh_config import (
        DEFAULT_KEY,
        DEFAULT_LISTEN,
        DEFAULT_TLS_LISTEN,
        ZenohSettings,
        build_config,
        tls_from_flags,
    )
    from fodmp_cli.threads import set_threads

    require_zenoh(zenoh_flag)
    tls = tls_from_flags(tls_root_ca, tls_cert, tls_key, tls_mutual)
    if listen:
        endpoints = tuple(listen)
    elif zenoh_config is not None:
        endpoints = ()  # the file's listen endpoints stand
    else:
        endpoints = (DEFAULT_TLS_LISTEN if tls else DEFAULT_LISTEN,)
    settings = ZenohSettings(mode, endpoints, tuple(connect or ()), tls, zenoh_config)
    build_config(settings, "server")  # every flag problem surfaces before the model is loaded
    set_threads(threads)
    path = resolve_policy_path(model)
    meta, tensors = read_policy_file(path, trust_unverified)
    policy = Policy(meta, tensors, seed=seed)
    say = (lambda line: None) if quiet else (lambda line: typer.echo(line, err=True))
    server = PolicyServer(
        policy,
        path,
        file_sha256(path),
        settings,
        key=key or DEFAULT_KEY,
        max_request_bytes=max_request_bytes,
        log_every=log_every,
        log=say,
    )
    stop = threading.Event()
    caught: list[str] = []

    def on_signal(signum: int, _frame: Any) -> None:
        caught.append(signal.Signals(signum).name)
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    started = time.time()
    try:
        server.start()
        where = ", ".join(endpoints) or f"the endpoints in {zenoh_config}"
        say(
            f"fodmp serve: {policy.method} {policy.kind} {path} on {server.key}/plan, {server.key}/info, "
            f"{server.key}/alive; listening on {where}{' (TLS)' if tls else ''}; SIGINT/SIGTERM stops"
        )
        while not stop.wait(0.5):
            if not server.is_alive():
                raise StageError(f"the plan worker stopped: {server.failure!r}")
    finally:
        server.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    summary = {
        "stage": "serve",
        "model": str(path),
        "model_sha256": server.info["model_sha256"],
        "key": server.key,
        "listen": list(endpoints),
        "tls": tls is not None,
        "stopped_by": caught[0] if caught else None,
        "seconds": time.time() - started,
        **server.log.summary(),
    }
    say(f"fodmp serve: stopped by {summary['stopped_by']}; session closed")
    emit(
        summary,
        as_json,
        f"served {summary['plans']} plans to {summary['requests']} requests "
        f"({sum(summary['errors'].values())} refused) in {summary['seconds']:.1f} s",
    )


def register(app: typer.Typer) -> None:
    app.command("serve")(serve_command)
