"""How a process joins the Zenoh network: :class:`BusConfig` (flags, environment, Zenoh config).

Peer mode on loopback by default (the first process binds the rendezvous port, the others
connect to it and find each other by gossip; no router needed), explicit listen/connect
endpoints, multicast scouting off unless asked, client mode to a ``zenohd`` router for
several hosts, or a whole Zenoh config file (``ZENOH_CONFIG``). Light: Zenoh is imported only
to build the session's config.
"""

from __future__ import annotations

import argparse
import os
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import zenoh

DEFAULT_PORT = 7447
MODES = ("peer", "client")



def key_expr_problem(text: str) -> str | None:
    """Why ``text`` is not a Zenoh key expression (Zenoh's reason, without its source location); None if it is one."""
    import zenoh

    try:
        zenoh.KeyExpr(text)
    except Exception as e:  # noqa: BLE001 - zenoh raises ZError
        return str(e).split(" at /")[0].split(": ", 1)[-1]
    return None


def _check_endpoint(ep: str) -> str:
    proto, sep, addr = ep.partition("/")
    if not sep or proto not in ("tcp", "udp", "tls", "quic", "unixsock-stream", "ws") or not addr:
        raise ValueError(f"bad endpoint {ep!r}: expected <proto>/<address>, e.g. tcp/127.0.0.1:7447")
    return ep


@dataclass(frozen=True)
class BusConfig:
    """How a process joins the Zenoh network."""

    mode: str = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    port: int = DEFAULT_PORT  # loopback rendezvous port of the peer default
    multicast: bool = False
    config_file: str | None = None
    shared_memory: bool = True
    router_wait_s: float = 30.0  # client mode: how long to keep trying a router that does not answer yet (0: fail at once)
    certs: str | None = None  # a `veg certs make` folder: mutual TLS as ``role`` (common.security)
    role: str = ""  # the certificate shown with ``certs``: the service's name (ServiceRuntime sets it), "veg" for commands

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"bus mode {self.mode!r}: expected one of {', '.join(MODES)}")
        if not 0 < self.port < 65536:
            raise ValueError(f"bus port {self.port} is out of range 1-65535")
        for ep in (*self.connect, *self.listen):
            _check_endpoint(ep)
        if not 0 <= self.router_wait_s <= 3600:
            raise ValueError(f"router wait {self.router_wait_s} s: 0 to 3600")
        if self.certs is not None:
            from common.security import check_certs

            check_certs(self.certs, self.role or None)
            plain = [ep for ep in (*self.connect, *self.listen) if not ep.startswith("tls/")]
            if plain or not (self.connect or self.listen):
                raise ValueError(f"--certs: every endpoint must be tls/HOST:PORT (got {plain or 'none'}); e.g. --mode client --connect tls/ROUTER:7447")
        if self.config_file is not None and not os.path.isfile(self.config_file):
            raise ValueError(f"Zenoh config file {self.config_file!r} does not exist")

    # -- building -----------------------------------------------------------

    @classmethod
    def from_env(cls, env: dict[str, str] | None = None, **overrides: Any) -> "BusConfig":
        """Settings from ``VEG_BUS_MODE``, ``VEG_BUS_CONNECT``/``VEG_BUS_LISTEN`` (comma-separated),
        ``VEG_BUS_PORT``, ``VEG_BUS_MULTICAST`` (1/0), ``VEG_BUS_SHM`` (1/0) and ``ZENOH_CONFIG``;
        ``overrides`` (not None) win."""
        env = dict(os.environ if env is None else env)
        split = lambda s: tuple(p.strip() for p in s.split(",") if p.strip())  # noqa: E731
        flag = lambda name, s: _parse_flag(name, s)  # noqa: E731
        values: dict[str, Any] = {}
        if "VEG_BUS_MODE" in env:
            values["mode"] = env["VEG_BUS_MODE"]
        if "VEG_BUS_CONNECT" in env:
            values["connect"] = split(env["VEG_BUS_CONNECT"])
        if "VEG_BUS_LISTEN" in env:
            values["listen"] = split(env["VEG_BUS_LISTEN"])
        if "VEG_BUS_PORT" in env:
            try:
                values["port"] = int(env["VEG_BUS_PORT"])
            except ValueError:
                raise ValueError(f"VEG_BUS_PORT={env['VEG_BUS_PORT']!r} is not a port number") from None
        if "VEG_BUS_MULTICAST" in env:
            values["multicast"] = flag("VEG_BUS_MULTICAST", env["VEG_BUS_MULTICAST"])
        if "VEG_BUS_SHM" in env:
            values["shared_memory"] = flag("VEG_BUS_SHM", env["VEG_BUS_SHM"])
        if env.get("ZENOH_CONFIG"):
            values["config_file"] = env["ZENOH_CONFIG"]
        if env.get("VEG_BUS_CERTS"):
            values["certs"] = env["VEG_BUS_CERTS"]
        if env.get("VEG_BUS_ROLE"):
            values["role"] = env["VEG_BUS_ROLE"]
        if "VEG_BUS_ROUTER_WAIT_S" in env:
            try:
                values["router_wait_s"] = float(env["VEG_BUS_ROUTER_WAIT_S"])
            except ValueError:
                raise ValueError(f"VEG_BUS_ROUTER_WAIT_S={env['VEG_BUS_ROUTER_WAIT_S']!r} is not a number of seconds") from None
        values.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**values)

    @staticmethod
    def add_arguments(parser: argparse.ArgumentParser) -> None:
        g = parser.add_argument_group("bus", "how to join the Zenoh network (defaults from VEG_BUS_* and ZENOH_CONFIG)")
        g.add_argument("--mode", choices=MODES, help="peer (default, no router needed) or client of a zenohd router")
        g.add_argument("--connect", action="append", metavar="ENDPOINT", help="endpoint to connect to, e.g. tcp/10.0.0.2:7447 (repeatable)")
        g.add_argument("--listen", action="append", metavar="ENDPOINT", help="endpoint to listen on (repeatable)")
        g.add_argument("--bus-port", type=int, dest="bus_port", help=f"loopback rendezvous port of the peer default ({DEFAULT_PORT})")
        g.add_argument("--multicast", action="store_true", default=None, help="turn on multicast scouting")
        g.add_argument("--zenoh-config", dest="zenoh_config", help="a Zenoh JSON5 config file")
        g.add_argument("--certs", dest="certs", metavar="DIR", help="mutual TLS with the certificates of `veg certs make DIR` (VEG_BUS_CERTS); "
                       "endpoints tls/HOST:PORT")
        g.add_argument("--router-wait-s", type=float, dest="router_wait_s", help="client mode: keep trying a router that does not answer "
                       "yet for this long, with backoff (default 30, or VEG_BUS_ROUTER_WAIT_S; 0: fail at once)")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "BusConfig":
        return cls.from_env(
            mode=args.mode,
            connect=tuple(args.connect) if args.connect else None,
            listen=tuple(args.listen) if args.listen else None,
            port=args.bus_port,
            multicast=args.multicast,
            config_file=args.zenoh_config,
            router_wait_s=getattr(args, "router_wait_s", None),
            certs=getattr(args, "certs", None),
        )

    def to_env(self) -> dict[str, str]:
        """The environment that gives a child process this same config."""
        env = {
            "VEG_BUS_MODE": self.mode,
            "VEG_BUS_PORT": str(self.port),
            "VEG_BUS_MULTICAST": "1" if self.multicast else "0",
            "VEG_BUS_SHM": "1" if self.shared_memory else "0",
        }
        if self.connect:
            env["VEG_BUS_CONNECT"] = ",".join(self.connect)
        if self.listen:
            env["VEG_BUS_LISTEN"] = ",".join(self.listen)
        if self.config_file:
            env["ZENOH_CONFIG"] = self.config_file
        env["VEG_BUS_ROUTER_WAIT_S"] = f"{self.router_wait_s:g}"
        if self.certs:
            env["VEG_BUS_CERTS"] = self.certs  # the role is each child's own service name
        return env

    def zenoh_config(self) -> zenoh.Config:
        import json

        import zenoh  # here: a config (veg up's parent, the launcher) needs no Zenoh until a session opens

        conf = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        rendezvous = f"tcp/127.0.0.1:{self.port}"
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast))
        if self.mode == "peer":
            listen = list(self.listen) or [rendezvous, "tcp/127.0.0.1:0"]
            connect = list(self.connect) or ([] if self.listen else [rendezvous])
        else:
            listen, connect = list(self.listen), list(self.connect) or [rendezvous]
        if listen or not self.config_file:
            conf.insert_json5("listen/endpoints", json.dumps(listen))
            # The rendezvous port is taken by whichever process came first: not an error.
            conf.insert_json5("listen/exit_on_failure", "false")
        if connect or not self.config_file:
            conf.insert_json5("connect/endpoints", json.dumps(connect))
            conf.insert_json5("connect/exit_on_failure", "false")
            conf.insert_json5("connect/timeout_ms", "0")
        conf.insert_json5("transport/shared_memory/enabled", json.dumps(self.shared_memory))
        if self.certs:
            from common.security import insert_tls

            for listen in (False, True):
                insert_tls(conf, self.certs, self.role or "veg", listen=listen)
        return conf


def _parse_flag(name: str, s: str) -> bool:
    low = s.strip().lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off", ""):
        return False
    raise ValueError(f"{name}={s!r}: expected 1 or 0")


def free_port() -> int:
    """A TCP port free on this host now (for a bus of its own: ``VEG_BUS_PORT``)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
