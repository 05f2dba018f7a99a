"""Command-line glue: ``pcw telemetry watch|record|replay``, ``pcw dashboard``, ``pcw router``, and the loop
options ``--no-telemetry``, ``--telemetry-endpoint``, ``--telemetry-config``, ``--realtime`` of ``pcw sim`` and
``pcw demo`` (``add_loop_options`` and ``listener_from_args``).

Passwords never go on the command line: ``--user NAME`` takes the password from the environment variable
``PCW_ZENOH_PASSWORD`` (or ``--password-file``).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from ..argtypes import PORT, bounded, existing_file, non_negative_float, positive_float, positive_int
from ..errors import InputError
from . import config as zconfig

PASSWORD_ENV = "PCW_ZENOH_PASSWORD"
# After a run the session answers info queries this long: up to a day (a typo must not keep a process alive
# for ever).
LINGER_S = bounded(float, 0, 86400, " s")


def zenoh_config_arg(text: str) -> str:
    """Argument type of ``--config``: an existing file, or the name of a shipped config."""
    import argparse

    path = Path(text)
    if path.is_file():
        return text
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a folder, not a Zenoh config file")
    try:
        zconfig.shipped_config(text)
    except zconfig.TelemetryConfigError:
        shipped = ", ".join(p.stem for p in zconfig.shipped_configs())
        raise argparse.ArgumentTypeError(f"no such file or shipped config {text!r} (shipped: {shipped})") from None
    return text


# --- shared connection options ----------------------------------------------------------------------------------
def _add_connection(p, *, prefix: str = "") -> None:
    dash = f"--{prefix}" if prefix else "--"
    p.add_argument(f"{dash}endpoint", dest=f"{prefix.replace('-', '_')}endpoint", default=zconfig.default_endpoint(),
                   metavar="EP", help=f"Zenoh endpoint: connect to a router there, else be the router "
                                      f"(default ${zconfig.ENDPOINT_ENV} or {zconfig.DEFAULT_ENDPOINT})")
    p.add_argument(f"{dash}config", dest=f"{prefix.replace('-', '_')}zenoh_config", default=None,
                   type=zenoh_config_arg, metavar="JSON5",
                   help="a full Zenoh session config instead (a file, or a shipped name such as client-dashboard)")
    p.add_argument(f"{dash}user", dest=f"{prefix.replace('-', '_')}user", default=None, metavar="NAME",
                   help=f"user name for the router's user/password authentication (password from ${PASSWORD_ENV} "
                        f"or {dash}password-file)")
    p.add_argument(f"{dash}password-file", dest=f"{prefix.replace('-', '_')}password_file", default=None,
                   type=existing_file, metavar="FILE", help="file holding the password (first line)")
    p.add_argument(f"{dash}allow-remote", dest=f"{prefix.replace('-', '_')}allow_remote", action="store_true",
                   help="allow endpoints that are not loopback (scouting stays off)")
    _add_tls(p, prefix)


def _add_tls(p, prefix: str = "") -> None:
    dash = f"--{prefix}" if prefix else "--"
    dest = prefix.replace("-", "_")
    p.add_argument(f"{dash}tls-ca", dest=f"{dest}tls_ca", default=None, type=existing_file, metavar="PEM",
                   help="CA certificate to trust on tls/ endpoints")
    p.add_argument(f"{dash}tls-cert", dest=f"{dest}tls_cert", default=None, type=existing_file, metavar="PEM",
                   help="this side's certificate (mutual TLS: given, it is sent and mTLS is on)")
    p.add_argument(f"{dash}tls-key", dest=f"{dest}tls_key", default=None, type=existing_file, metavar="PEM",
                   help=f"the private key of {dash}tls-cert")


def _tls(ca, cert, key) -> zconfig.TlsFiles | None:
    """TlsFiles from the --tls-* options (None without --tls-ca); a named file must exist."""
    if ca is None:
        if cert or key:
            raise InputError("--tls-cert/--tls-key: need --tls-ca (the CA that signed the other side)")
        return None
    if bool(cert) != bool(key):
        raise InputError(f"--tls-cert and --tls-key go together, got cert {cert!r} and key {key!r}")
    for flag, value in (("--tls-ca", ca), ("--tls-cert", cert), ("--tls-key", key)):
        if value and not Path(value).is_file():
            raise InputError(f"{flag}: no such file {value!r}")
    return zconfig.TlsFiles(str(ca), cert, key, mtls=bool(cert))


def _credentials(user, password_file) -> zconfig.Credentials | None:
    if user is None:
        return None
    if password_file:
        path = Path(password_file)
        if not path.is_file():
            raise InputError(f"--password-file: no such file {password_file!r}")
        password = path.read_text(encoding="utf-8").splitlines()[0].strip() if path.read_text().strip() else ""
    else:
        password = os.environ.get(PASSWORD_ENV)
    if not password:
        raise InputError(f"--user {user!r}: no password (set ${PASSWORD_ENV} or pass --password-file)")
    return zconfig.Credentials(user, password)


def _session_options(endpoint, zenoh_config, user, password_file, allow_remote, tls=None) -> dict:
    """Keyword arguments for TelemetryPublisher / Receiver / replay from the connection options."""
    creds = _credentials(user, password_file)
    if zenoh_config is None:
        out = {"endpoint": endpoint, "allow_remote": allow_remote}
        if creds is not None:
            out["credentials"] = creds
        if tls is not None:
            out["tls"] = tls
        return out
    path = Path(zenoh_config)
    if not path.is_file():
        path = zconfig.shipped_config(zenoh_config)
    zcfg = zconfig.to_zenoh(path)
    if creds is not None:
        zcfg.insert_json5("transport/auth/usrpwd/user", json.dumps(creds.user))
        zcfg.insert_json5("transport/auth/usrpwd/password", json.dumps(creds.password))
    if endpoint != zconfig.DEFAULT_ENDPOINT:
        zcfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
    if tls is not None:
        link = {"root_ca_certificate": tls.root_ca, "enable_mtls": tls.mtls}
        if tls.certificate:
            link.update(connect_certificate=tls.certificate, connect_private_key=tls.private_key)
        for key, value in link.items():
            zcfg.insert_json5(f"transport/link/tls/{key}", json.dumps(value))
    return {"zenoh_config": zcfg, "allow_remote": allow_remote}


def _options(args, prefix: str = "") -> dict:
    """``_session_options`` from parsed arguments (``prefix`` "telemetry_" for the loop options)."""
    get = lambda name: getattr(args, prefix + name, None)  # noqa: E731
    return _session_options(get("endpoint"), get("zenoh_config"), get("user"), get("password_file"),
                            get("allow_remote"), _tls(get("tls_ca"), get("tls_cert"), get("tls_key")))


# --- sim / demo options ---------------------------------------------------------------------------------------
def add_loop_options(parser) -> None:
    """``--no-telemetry``, ``--telemetry-endpoint``, ``--telemetry-config``, ``--telemetry-user``, ``--realtime``."""
    g = parser.add_argument_group("live telemetry (docs/telemetry.md)")
    g.add_argument("--no-telemetry", action="store_true", help="do not publish telemetry on Zenoh")
    _add_connection(g, prefix="telemetry-")
    g.add_argument("--telemetry-ros2", nargs="?", type=non_negative_float, const=50.0, default=0.0, metavar="HZ",
                   help="also publish ROS 2 CDR JointState and Odometry at HZ (default 50 when given; 0: off)")
    g.add_argument("--realtime", nargs="?", type=positive_float, const=1.0, default=None, metavar="SPEED",
                   help="pace the run to the wall clock (SPEED times real time, default 1); telemetry then drops "
                        "(and counts) samples rather than slow the loop")
    g.add_argument("--telemetry-linger", type=LINGER_S, default=None, metavar="S",
                   help="keep answering info queries S seconds after the run, 0 to 86400 (default 3; 0: close at once)")
    g.add_argument("--telemetry-wire", choices=("batch", "json"), default="batch",
                   help="batch: binary batches of samples (default, cheap); json: one JSON message per sample")


def listener_from_args(args, robot_name: str):
    """The loop listener the options ask for (telemetry publisher, realtime pacer, both), or None.

    Telemetry on by default at the default endpoint; if that endpoint can be neither reached nor listened on,
    the run goes on without telemetry (a warning says why). An endpoint or config given explicitly must work.
    """
    from ..listeners import Listeners, RealtimePacer
    from .publisher import TelemetryPublisher

    listeners = []
    if getattr(args, "realtime", None) is not None:
        listeners.append(RealtimePacer(args.realtime))
    if not getattr(args, "no_telemetry", False):
        explicit = (args.telemetry_endpoint != zconfig.DEFAULT_ENDPOINT or args.telemetry_zenoh_config is not None
                    or args.telemetry_user is not None)
        options = _options(args, "telemetry_")
        realtime = getattr(args, "realtime", None) is not None
        linger = getattr(args, "telemetry_linger", None)
        if linger is not None:
            options["linger_s"] = linger
        listeners.append(TelemetryPublisher(_key_safe(robot_name), required=explicit,
                                            ros2_rate_hz=getattr(args, "telemetry_ros2", 0.0) or 0.0,
                                            congestion="drop" if realtime else "block",
                                            wire=getattr(args, "telemetry_wire", "batch") or "batch", **options))
    if not listeners:
        return None
    return listeners[0] if len(listeners) == 1 else Listeners(*listeners)


def _key_safe(name: str) -> str:
    """A robot name as one key chunk (spaces and separators become ``_``)."""
    out = "".join(c if c.isalnum() or c in "-_." else "_" for c in str(name))
    return out or "robot"


# --- commands -------------------------------------------------------------------------------------------------
def add_commands(subparsers) -> None:
    """Register ``telemetry watch|record|replay``, ``dashboard`` and ``router`` on the ``pcw`` parser."""
    tp = subparsers.add_parser("telemetry", help="watch, record or replay live telemetry (Zenoh)")
    tsub = tp.add_subparsers(dest="telemetry_command", required=True)

    p = tsub.add_parser("watch", help="live terminal view: rates, gaps, latest values")
    p.add_argument("--robot", default="*", help="robot name (default: every robot)")
    p.add_argument("--duration", type=positive_float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--until-finished", type=positive_int, nargs="?", const=1, default=0, metavar="N",
                   help="stop when N runs have finished, each with all its samples (N default 1: a `pcw demo` "
                        "of four controllers is four runs)")
    p.add_argument("--interval", type=positive_float, default=0.5, metavar="S",
                   help="screen refresh period (default 0.5)")
    _add_connection(p)
    p.set_defaults(func=cmd_watch, command="telemetry watch")

    p = tsub.add_parser("record", help="record telemetry to MCAP (Foxglove) or per-stream CSV")
    p.add_argument("--out", required=True, help="run.mcap or run.csv (one CSV per stream: run.state.csv, ...)")
    p.add_argument("--robot", default="*", help="robot name (default: every robot)")
    p.add_argument("--duration", type=positive_float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--until-finished", type=positive_int, nargs="?", const=1, default=0, metavar="N",
                   help="stop when N runs have finished, each with all its samples (N default 1: a `pcw demo` "
                        "of four controllers is four runs)")
    _add_connection(p)
    p.set_defaults(func=cmd_record, command="telemetry record")

    p = tsub.add_parser("replay", help="re-publish an MCAP recording on its keys")
    p.add_argument("file", help="an MCAP file written by pcw telemetry record")
    p.add_argument("--speed", type=non_negative_float, default=1.0,
                   help="times real time; 0 = as fast as possible (default 1)")
    _add_connection(p)
    p.set_defaults(func=cmd_replay, command="telemetry replay")

    p = tsub.add_parser("foxglove", help="bridge the live streams to Foxglove (WebSocket on 127.0.0.1:8765)")
    p.add_argument("--port", type=PORT, default=8765, help="Foxglove WebSocket port (default 8765; 0: any free)")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    p.add_argument("--robot", default="*", help="robot name (default: every robot)")
    p.add_argument("--duration", type=positive_float, default=None, metavar="S", help="stop after S seconds")
    _add_connection(p)
    p.set_defaults(func=cmd_foxglove, command="telemetry foxglove")

    p = subparsers.add_parser("dashboard", help="live web dashboard on http://127.0.0.1:PORT (no external fetch)")
    p.add_argument("--port", type=PORT, default=8050, help="HTTP and WebSocket port (default 8050; 0: any free)")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    p.add_argument("--robot", default="*", help="robot name (default: every robot)")
    p.add_argument("--duration", type=positive_float, default=None, metavar="S", help="stop after S seconds")
    _add_connection(p)
    p.set_defaults(func=cmd_dashboard, command="dashboard")

    p = subparsers.add_parser("router", help="a Zenoh router for telemetry (plain, or the deployment config)")
    p.add_argument("--config", dest="router_config", default=None, type=zenoh_config_arg, metavar="JSON5",
                   help="router config file or shipped name (router-deploy: user/password and deny-by-default ACL)")
    p.add_argument("--deploy", action="store_true",
                   help="the shipped deployment config (same as --config router-deploy): per-robot accounts, "
                        "read-only dashboards")
    p.add_argument("--deploy-tls", action="store_true",
                   help="the deployment config on TLS with mutual authentication (--config router-deploy-tls); "
                        "certificates from --tls-ca, --tls-cert, --tls-key")
    p.add_argument("--endpoint", default=None, metavar="EP",
                   help=f"listen endpoint (default {zconfig.DEFAULT_ENDPOINT}, or the config's)")
    p.add_argument("--users", default=None, type=existing_file, metavar="FILE",
                   help="user:password file for the deployment config (mode 600: refused if others may read it)")
    p.add_argument("--identity", choices=("account", "certificate", "both"), default=None,
                   help="who a client is: its account, its client certificate's common name (mTLS; --users then "
                        "lists names, no passwords), or both agreeing (default: both with --deploy-tls, else "
                        "account)")
    p.add_argument("--allow-remote", action="store_true", help="allow endpoints that are not loopback")
    p.add_argument("--duration", type=positive_float, default=None, metavar="S", help="stop after S seconds")
    _add_tls(p)
    p.set_defaults(func=cmd_router, command="router")


def _receiver(args, raw: bool = False):
    from .tools import Receiver

    return Receiver(args.robot, raw=raw, **_options(args))


def cmd_watch(args) -> int:
    from .tools import watch

    with _receiver(args) as rx:
        stats = watch(rx, duration_s=args.duration, interval_s=args.interval, until_finished=args.until_finished)
    missing = sum(s["missing"] for s in stats["streams"].values())
    print(f"{sum(s['samples'] for s in stats['streams'].values())} samples, {missing} missing, "
          f"{stats['invalid']} invalid")
    return _interrupted(stats)


def _interrupted(result: dict) -> int:
    """Exit code of a tool stopped by Ctrl-C after it reported and closed its files: 130 (else 0)."""
    if result.get("interrupted"):
        print("interrupted", file=sys.stderr)
        return 130
    return 0


def cmd_record(args) -> int:
    from .tools import missing_lines, record

    if Path(args.out).suffix.lower() not in (".mcap", ".csv"):
        raise InputError(f"record --out: must end in .mcap or .csv, got {args.out!r}")
    with _receiver(args) as rx:
        print(f"recording pcw/{args.robot}/telemetry/** ({rx.role}) to {args.out}; Ctrl-C to stop",
              file=sys.stderr)
        result = record(rx, Path(args.out), duration_s=args.duration, until_finished=args.until_finished)
    missing = sum(s["missing"] for s in result["streams"].values())
    frames = f" and {result['foxglove_messages']} Foxglove pose/tf/scene messages" if result.get("foxglove_messages") else ""
    print(f"recorded {result['messages']} messages ({missing} missing, {result['invalid']} invalid){frames} to "
          f"{', '.join(result['files']) or args.out}")
    for line in missing_lines(result):
        print(line)
    return _interrupted(result)


def cmd_replay(args) -> int:
    from .tools import read_mcap, replay

    read_mcap(Path(args.file))   # a file that is not a recording: one line, exit 2, before any session opens
    options = _options(args)
    result = replay(Path(args.file), speed=args.speed, **options)
    print(f"replayed {result['messages']} messages of {', '.join(result['robots']) or 'no robot'} "
          f"({result['sim_seconds']:.2f} s of sim time at {args.speed:g} x)")
    return 0


def cmd_foxglove(args) -> int:
    try:
        from .foxglove import serve
    except ImportError:   # pragma: no cover - depends on the environment
        raise InputError("telemetry foxglove: needs the foxglove-sdk package (pip install foxglove-sdk)") from None
    with _receiver(args) as rx:
        result = serve(rx, host=args.host, port=args.port, allow_remote=args.allow_remote,
                       duration_s=args.duration,
                       ready=lambda url: print(f"foxglove bridge on {url}: open it in Foxglove (Open connection, "
                                               f"Foxglove WebSocket); Ctrl-C to stop", flush=True))
    print(f"bridged {result['logged']} samples of {', '.join(result['robots']) or 'no robot'}")
    return 0


def cmd_dashboard(args) -> int:
    from .dashboard import serve

    options = _options(args)
    serve(host=args.host, port=args.port, robot=args.robot, duration_s=args.duration,
          allow_remote=args.allow_remote, receiver_options=options,
          ready=lambda url: print(f"dashboard on {url} (Ctrl-C to stop)", flush=True))
    return 0


def cmd_router(args) -> int:
    from .router import router_config, run_router

    chosen = [name for flag, name in ((args.deploy, "router-deploy"), (args.deploy_tls, "router-deploy-tls"),
                                      (args.router_config is not None, args.router_config)) if flag]
    if len(set(chosen)) > 1:
        raise InputError(f"router: {' and '.join(chosen)} are different configs; pick one")
    config = chosen[0] if chosen else None
    tls = _tls(args.tls_ca, args.tls_cert, args.tls_key)
    if config == "router-deploy-tls" and tls is None:
        raise InputError("router --deploy-tls: needs --tls-ca, --tls-cert and --tls-key (the router's certificate)")
    cfg = router_config(config, endpoint=args.endpoint, users=args.users, tls=tls, identity=args.identity)
    where = args.endpoint or (json.loads(cfg.get_json("listen/endpoints"))[0] if config else zconfig.DEFAULT_ENDPOINT)
    try:
        run_router(cfg, allow_remote=args.allow_remote, duration_s=args.duration,
                   ready=lambda s: print(f"zenoh router {s.zid()} on {where} (Ctrl-C to stop)", flush=True))
    except zconfig.TelemetryConnectError as exc:
        if "in use" in str(exc):
            raise zconfig.TelemetryConfigError(f"router: {where} is taken by another process (Address already in "
                                               f"use); pick another with --endpoint") from None
        raise
    return 0
