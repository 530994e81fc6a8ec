"""``veg logs SERVICE --log-dir DIR``: one service's lines from ``veg up --log-dir DIR`` (the last
``-n``, then ``--follow`` new ones until Ctrl-C)."""

from __future__ import annotations

import argparse
import sys
import time
from collections import deque
from pathlib import Path

from common.config import parse
from common.launcher import log_name


def logs_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="veg logs", description="Show a service's log written by `veg up --log-dir DIR`.")
    parser.add_argument("service", help="the service as veg up named it: sim, objects-1, sim@demo, or up (the launcher)")
    parser.add_argument("--log-dir", default="out/logs", metavar="DIR", help="the folder given to veg up --log-dir (default out/logs)")
    parser.add_argument("-n", "--lines", type=int, default=50, help="last lines to print (0: all)")
    parser.add_argument("-f", "--follow", action="store_true", help="keep printing new lines until Ctrl-C")

    def build(a) -> Path:
        folder = Path(a.log_dir)
        if not folder.is_dir():
            raise ValueError(f"no log folder {folder}: start the services with veg up ... --log-dir {folder}")
        path = folder / f"{log_name(a.service)}.log"
        if not path.is_file():
            have = sorted(p.stem for p in folder.glob("*.log"))
            raise ValueError(f"no log of {a.service!r} in {folder}; logs there: {', '.join(have) or '(none)'}")
        if a.lines < 0:
            raise ValueError(f"--lines {a.lines}: must not be negative")
        return path

    args, path = parse(parser, argv, build)
    with open(path, encoding="utf-8", errors="replace") as f:
        tail = deque(f, maxlen=args.lines or None)
        sys.stdout.writelines(tail)
        sys.stdout.flush()
        if not args.follow:
            return 0
        try:
            while True:
                line = f.readline()
                if line:
                    sys.stdout.write(line)
                    sys.stdout.flush()
                else:
                    time.sleep(0.2)
        except KeyboardInterrupt:
            return 0
