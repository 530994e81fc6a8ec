"""A separate process that subscribes (reliable mode) to KEY, says ``ready``, then prints the
``header.seq`` of each RobotState it got, as JSON, once it has N or after TIMEOUT seconds."""

from __future__ import annotations

import json
import sys
import threading
import time

from common.bus import Bus, BusConfig
from common.messages import RobotState


def main() -> None:
    key, n, timeout = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    got: list[int] = []
    enough = threading.Event()

    def on(msg: RobotState) -> None:
        got.append(msg.header.seq)
        if len(got) >= n:
            enough.set()

    with Bus(BusConfig.from_env()) as bus:
        bus.subscribe(key, RobotState, on, mode="reliable")
        print("ready", flush=True)
        enough.wait(timeout)
        time.sleep(0.3)  # a duplicate would arrive now
    print(json.dumps(got), flush=True)


if __name__ == "__main__":
    main()
