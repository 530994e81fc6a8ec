"""A separate process that publishes numbered RGB-D frames at a steady rate, as a camera does
(best effort: dropped under congestion), for a number of seconds.

    python -m tests.helpers.publish_steady KEY HZ SECONDS [WIDTH HEIGHT [HISTORY]]

Frame i has seq i and depth pixels equal to i % 65536; prints ``publishing`` when the first
frame goes out and ``sent N`` at the end. ``HISTORY`` > 0 publishes as the sim does (reliable,
never blocking, a zenoh.ext history of that many frames) and stays up 1.5 s after the last
frame (a recovery round of the subscribers).
"""

from __future__ import annotations

import sys
import time

from common.bus import Bus, BusConfig
from common.messages import RGBDFrame
from tests.helpers.publish_frames import frame


def main() -> None:
    key, hz, seconds = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
    w, h = (int(sys.argv[4]), int(sys.argv[5])) if len(sys.argv) > 5 else (64, 48)
    history = int(sys.argv[6]) if len(sys.argv) > 6 else 0
    frames = [frame(i, w, h) for i in range(2)]
    with Bus(BusConfig.from_env()) as bus:
        pub = bus.publisher(key, RGBDFrame, reliable=True, block=False, history=history) if history else bus.publisher(key, RGBDFrame)
        if not pub.wait_matched(30.0):
            sys.exit("no subscriber")
        time.sleep(0.3)
        t0 = time.monotonic()
        i = 0
        print("publishing", flush=True)
        while time.monotonic() - t0 < seconds:
            due = t0 + i / hz
            if (d := due - time.monotonic()) > 0:
                time.sleep(d)
            f = frames[i % 2]
            f.depth.data[...] = i % 65536
            f.header.stamp_ns = time.time_ns()
            pub.publish(f)
            i += 1
        time.sleep(1.5 if history else 0.5)
    print("sent", i, flush=True)


if __name__ == "__main__":
    main()
