"""Hosts made of Linux network namespaces, for tests and benches of several hosts on one machine.

:class:`Hosts` makes three namespaces, ``<tag>-r`` (the router's host), ``<tag>-p`` (perception) and
``<tag>-c`` (control), and two veth links: 10.77.1.0/24 between the router's host and perception,
10.77.2.0/24 between the router's host and control. Perception and control have no route to each
other: everything between them passes the router. Needs root and iproute2's ``ip``;
:func:`unavailable` says why not, before anything is made.
"""

from __future__ import annotations

import os
import shutil
import subprocess

ROUTER_TO_PERCEPTION = "tcp/10.77.1.1:7447"  # what a perception host connects to
ROUTER_TO_CONTROL = "tcp/10.77.2.1:7447"  # what the control host connects to


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)


def unavailable() -> str | None:
    """Why namespaces cannot be made here (None: they can)."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "no ip command (iproute2)"
    return None


class Hosts:
    def __init__(self, tag: str):
        why = unavailable()
        if why:
            raise RuntimeError(why)
        self.r, self.p, self.c = f"{tag}-r", f"{tag}-p", f"{tag}-c"
        self.made: list[str] = []
        try:
            for ns in (self.r, self.p, self.c):
                self._ok("netns", "add", ns)
                self.made.append(ns)
                self._ok("-n", ns, "link", "set", "lo", "up")
            for i, (ns, name) in enumerate(((self.p, "p"), (self.c, "c")), start=1):
                a, b = f"{tag[-6:]}{name}r", f"{tag[-6:]}{name}h"  # interface names: at most 15 characters
                self._ok("link", "add", a, "type", "veth", "peer", "name", b)
                self._ok("link", "set", a, "netns", self.r)
                self._ok("link", "set", b, "netns", ns)
                self._ok("-n", self.r, "addr", "add", f"10.77.{i}.1/24", "dev", a)
                self._ok("-n", ns, "addr", "add", f"10.77.{i}.2/24", "dev", b)
                self._ok("-n", self.r, "link", "set", a, "up")
                self._ok("-n", ns, "link", "set", b, "up")
        except RuntimeError:
            self.close()
            raise

    @staticmethod
    def _ok(*args: str) -> None:
        r = _ip(*args)
        if r.returncode:
            raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")

    @staticmethod
    def cmd(ns: str, *argv: str) -> list[str]:
        """``argv`` run inside namespace ``ns``."""
        return ["ip", "netns", "exec", ns, *argv]

    def close(self) -> None:
        for ns in self.made:
            _ip("netns", "del", ns)  # its veth ends go with it
        self.made = []

    def __enter__(self) -> "Hosts":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
