"""``veg router``: a Zenoh router from the Python package (no zenohd binary), for several hosts:
every service on every host runs ``--mode client --connect tcp/ROUTER:7447``."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading

from common.bus_config import DEFAULT_PORT, _check_endpoint
from common.config import parse


def router_config(listen: list[str], connect: list[str], config_file: str | None):
    import zenoh

    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    conf.insert_json5("mode", json.dumps("router"))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    return conf


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="veg router", description=__doc__.split("\n\n")[0])
    parser.add_argument("--listen", action="append", metavar="ENDPOINT",
                        help=f"endpoint to listen on (repeatable; default tcp/127.0.0.1:{DEFAULT_PORT}: this host only. "
                             f"For other hosts: tcp/0.0.0.0:{DEFAULT_PORT}, with TLS and access control where the network is shared)")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="another router to connect to (repeatable)")
    parser.add_argument("--certs", default=None, metavar="DIR", help="mutual TLS with `veg certs make DIR`'s certificates (role router) "
                        "and access control by role (common/security.py); endpoints tls/HOST:PORT")
    parser.add_argument("--zenoh-config", default=None, help="a Zenoh JSON5 config file; the flags above win")

    def build(a) -> list[str]:
        listen = a.listen or [f"{'tls/localhost' if a.certs else 'tcp/127.0.0.1'}:{DEFAULT_PORT}"]
        for ep in (*listen, *a.connect):
            _check_endpoint(ep)
        if a.certs:
            from common.security import check_certs

            check_certs(a.certs, "router")
            plain = [ep for ep in (*listen, *a.connect) if not ep.startswith("tls/")]
            if plain:
                raise ValueError(f"--certs: every endpoint must be tls/HOST:PORT, got {', '.join(plain)}")
        return listen

    args, listen = parse(parser, argv, build)
    import zenoh

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        conf = router_config(listen, args.connect, args.zenoh_config)
        if args.certs:
            from common.security import access_control, insert_tls

            for side in (True, False):
                insert_tls(conf, args.certs, "router", listen=side)
            conf.insert_json5("access_control", json.dumps(access_control()))
        session = zenoh.open(conf)
    except Exception as e:  # noqa: BLE001 - zenoh raises plain exceptions
        print(f"veg router: error: could not start a router on {', '.join(listen)}: {str(e).split('  at ')[0]}", file=sys.stderr)
        return 2
    try:
        how = "mutual TLS, access control by role" if args.certs else "no authentication: a trusted network only"
        print(f"veg router: listening on {', '.join(listen)} ({how}; zid {session.info.zid()}); Ctrl-C stops", flush=True)
        stop.wait()
    finally:
        session.close()
    return 0
