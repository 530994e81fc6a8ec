"""A separate process that publishes N RGB-D frames (numbered in their pixels) on a key.

    python -m tests.helpers.publish_frames KEY N [GARBAGE_AT [mixed]]
"""

from __future__ import annotations

import sys
import time

import numpy as np

from common.bus import Bus, BusConfig
from common import keys
from common.messages import CameraCalibration, Header, RawImage, RGBDFrame, RobotState


def frame(i: int, w: int = 64, h: int = 48) -> RGBDFrame:
    color = np.full((h, w, 3), i % 256, np.uint8)
    depth = np.full((h, w), i, np.uint16)
    return RGBDFrame(header=Header.now("front"), color=RawImage.of(color, "rgb8"), depth=RawImage.of(depth, "16UC1"),
                     calibration=CameraCalibration.pinhole(np.array([[50.0, 0, w / 2], [0, 50.0, h / 2], [0, 0, 1]]), w, h))


def main() -> None:
    key, n = sys.argv[1], int(sys.argv[2])
    garbage_at = int(sys.argv[3]) if len(sys.argv) > 3 else -1
    mixed = len(sys.argv) > 4 and sys.argv[4] == "mixed"  # also robot states on a second key
    with Bus(BusConfig.from_env()) as bus:
        pub = bus.publisher(key, RGBDFrame, reliable=True)
        state = bus.publisher(keys.sim_robot_state("robot"), RobotState, reliable=True)
        # Matched (and the set of peers settled: wait_matched) is when a subscriber gets every frame.
        if not pub.wait_matched(20.0) or (mixed and not state.wait_matched(20.0)):
            sys.exit("no subscriber")
        for i in range(n):
            if i == garbage_at:
                bus.session.put(key, b"\x93not a veg message", encoding=RGBDFrame.encoding())
            pub.publish(frame(i))
            if mixed:
                state.publish(RobotState(header=Header.now("table"), t=i))
            time.sleep(0.005)
    # No wait at the end: closing the session hands Zenoh's queued reliable frames to the link
    # before it closes (the transport drains its pipeline), so the subscribers have them all.
    print("published", n, flush=True)


if __name__ == "__main__":
    main()
