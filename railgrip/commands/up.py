"""``railgrip up [PIPELINE.toml]``: start a zenoh router and a pipeline of services; stop on Ctrl-C.

The pipeline file's format and what starting one does: :mod:`railgrip.orchestrate.launch`.
With no file, ``railgrip up`` runs the shipped ``pipelines/default.toml``; ``--listen``
overrides its ``[router] listen``; ``--http HOST:PORT`` sets where its ``web`` service (the
live view) listens; ``--data DIR`` is the data folder (lsq's state, the aggregator's
snapshot; ``{data}`` in the pipeline's args); ``--no-standby`` makes restarts cold starts;
``--dry-run`` prints the command lines and starts nothing. Of a pipeline with ``[[host]]``
tables, ``--host NAME`` runs that host's part (its router meshed with the others', the
services placed on it).
"""

from __future__ import annotations

import argparse
import shlex
from dataclasses import replace

from railgrip.errors import ConfigError
from railgrip.orchestrate.launch import Pipeline, load_pipeline, plan, run_pipeline


def configure(parser: argparse.ArgumentParser) -> None:
    parser.epilog = (
        "examples:\n  railgrip up\n  railgrip up --dry-run\n"
        "  railgrip up my-pipeline.toml --listen tcp/127.0.0.1:7448\n"
        "  railgrip up --http 127.0.0.1:8080\n"
        "  railgrip up --data /var/lib/railgrip"
    )
    parser.add_argument(
        "pipeline",
        nargs="?",
        default=None,
        metavar="PIPELINE",
        help="pipeline file (TOML; default: the shipped pipelines/default.toml)",
    )
    parser.add_argument("--listen", metavar="ENDPOINT", help="override [router] listen")
    parser.add_argument(
        "--host",
        metavar="NAME",
        help="of a pipeline with [[host]] tables: run this host's part (its router, meshed "
        "with the others', and the services placed on it)",
    )
    parser.add_argument(
        "--secure",
        metavar="DIR",
        help="run secured with this directory of `railgrip secure init`: TLS, client "
        "certificates, user/password, access control (listen tls/...; tcp/... with "
        "user/password and access control for a directory written with --no-tls)",
    )
    parser.add_argument(
        "--http",
        metavar="HOST:PORT",
        help="where the web service's live view listens (default: its own, 127.0.0.1:8470)",
    )
    parser.add_argument(
        "--data",
        metavar="DIR",
        default=None,
        help="data folder: what the services keep across restarts ({data} in a pipeline's "
        "args; default: <user state folder>/<fleet>, ~/.local/state/railgrip/<fleet>)",
    )
    parser.add_argument(
        "--no-standby",
        dest="standby",
        action="store_false",
        help="start no standby processes: every restart is a cold start (seconds, not a "
        "fraction of one)",
    )
    parser.add_argument(
        "--dry-run", action="store_true", help="print the command lines and start nothing"
    )
    parser.add_argument(
        "--grace", type=float, default=5.0, metavar="S", help="seconds between stop signals"
    )
    parser.add_argument(
        "--router-timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="seconds to wait for the router to accept sessions",
    )


def run(args: argparse.Namespace) -> int:
    pipeline = load_pipeline(args.pipeline)
    if pipeline.hosts:
        from railgrip.orchestrate.launch import for_host

        if args.host is None:
            names = ", ".join(h.name for h in pipeline.hosts)
            raise ConfigError(f"{pipeline.source} has hosts ({names}): give --host NAME")
        if args.listen or args.secure:
            raise ConfigError(
                "--listen and --secure take a pipeline on one router: each [[host]] says "
                "where its router listens"
            )
        pipeline = for_host(pipeline, args.host)
    elif args.host is not None:
        raise ConfigError(f"--host {args.host}: {pipeline.source} has no [[host]] tables")
    if args.secure:
        from railgrip.orchestrate.launch import with_secure

        pipeline = with_secure(pipeline, args.secure, args.listen)
    elif args.listen:
        pipeline = replace(pipeline, listen=args.listen)
    if args.http:
        pipeline = with_http(pipeline, args.http)
    if args.dry_run:
        for cmd in plan(pipeline, args.data):
            print(shlex.join(cmd))
        return 0
    return run_pipeline(
        pipeline,
        grace_s=args.grace,
        router_timeout_s=args.router_timeout,
        data=args.data,
        standby=args.standby,
    )


def with_http(pipeline: Pipeline, http: str) -> Pipeline:
    """``pipeline`` with ``--http HTTP`` in the args of its ``web`` service (replacing one
    given there); ConfigError when it has none, or ``http`` is not a HOST:PORT it may take."""
    from railgrip.services.web import parse_http

    services = []
    found = False
    for svc in pipeline.services:
        if svc.name == "web" and svc.module is None:
            found = True
            args = list(svc.args)
            while "--http" in args:
                i = args.index("--http")
                del args[i : i + 2]
            parse_http(http, allow_remote="--allow-remote" in args)
            svc = replace(svc, args=(*args, "--http", http))
        services.append(svc)
    if not found:
        raise ConfigError(f"--http {http}: {pipeline.source} has no web service to serve it")
    return replace(pipeline, services=tuple(services))
