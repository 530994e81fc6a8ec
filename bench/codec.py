"""The message codec alone: encode and decode of a 640x480 RGB-D frame and of a small message.

``reused`` is :func:`common.codec.encode_reused`, what a publisher does (the same bytes, into
the thread's reused buffer). Each case is timed side by side with plain msgpack on the same wire map (``msgpack.packb`` of
the map, ``msgpack.unpackb`` of the payload, which neither checks types nor wraps arrays), so
the ratio codec/msgpack is comparable across runs on a noisy machine.

    python bench/codec.py [--quick]

Last line: JSON with microseconds per operation (best of interleaved rounds) and the
codec/msgpack ratios.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Callable

import msgpack
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common.codec import encode_reused  # noqa: E402
from common.messages import CameraCalibration, Header, RawImage, RGBDFrame, RobotState, decode, encode  # noqa: E402
from common.service import tune_malloc  # noqa: E402

W, H = 640, 480


def make_frame() -> RGBDFrame:
    rng = np.random.default_rng(0)
    color = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    depth = rng.integers(0, 4000, (H, W), dtype=np.uint16)
    K = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])
    return RGBDFrame(header=Header.now("front", 7), color=RawImage.of(color, "rgb8"), depth=RawImage.of(depth, "16UC1"), calibration=CameraCalibration.pinhole(K, W, H))


def make_small() -> RobotState:
    return RobotState(header=Header.now("robot", 3), t=12, joint_positions=np.linspace(0, 1, 7), ee_yaw=0.3, gripper=0.04)


def per_op_us(fn: Callable[[], Any], n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="small counts, done within 30 s")
    args = parser.parse_args()
    tune_malloc()  # as a service process does at start-up
    n_frame, n_small, rounds = (100, 5000, 3) if args.quick else (500, 30000, 5)
    result: dict[str, Any] = {}
    print(f"{'case':<6} {'op':<7} {'codec us':>9} {'msgpack us':>11} {'ratio':>7}")
    for name, msg, n in (("frame", make_frame(), n_frame), ("small", make_small(), n_small)):
        cls = type(msg)
        payload = encode(msg)
        wire = msgpack.unpackb(payload)
        assert msgpack.packb(wire, use_bin_type=True) == payload  # the same bytes as msgpack's
        for op, ours, plain in (
            ("encode", lambda: encode(msg), lambda: msgpack.packb(wire, use_bin_type=True)),  # noqa: B023 - timed within this iteration
            ("reused", lambda: encode_reused(msg), lambda: msgpack.packb(wire, use_bin_type=True)),  # noqa: B023 - timed within this iteration
            ("decode", lambda: decode(payload, cls), lambda: msgpack.unpackb(payload)),  # noqa: B023 - timed within this iteration
        ):
            a, b = math.inf, math.inf
            for _ in range(rounds):  # interleaved: the machine is shared and noisy
                a = min(a, per_op_us(ours, n))
                b = min(b, per_op_us(plain, n))
            print(f"{name:<6} {op:<7} {a:>9.1f} {b:>11.1f} {a / b:>7.2f}")
            result[f"{name}_{op}_us"] = round(a, 2)
            result[f"{name}_{op}_msgpack_us"] = round(b, 2)
            result[f"{name}_{op}_ratio"] = round(a / b, 3)
    result["frame_bytes"] = len(encode(make_frame()))
    result["quick"] = args.quick
    print(json.dumps(result))


if __name__ == "__main__":
    main()
