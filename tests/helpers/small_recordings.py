"""Small MCAP files written in-process, for the tests of ``common/recording`` (no bus, no recorder)."""

from __future__ import annotations

from pathlib import Path

import msgpack
import numpy as np

from common.messages import Action, Header, RobotState, encode
from common.recording.sink import McapSink

STATE = "veg/robot/sim/robot/state"
RGBD = "veg/robot/camera/front/rgbd"
ACTION = "veg/robot/sim/robot/action"


def state(seq: int, stamp_ns: int | None = None) -> bytes:
    return encode(RobotState(header=Header(stamp_ns=10**9 + seq if stamp_ns is None else stamp_ns, seq=seq), t=seq))


def state_t(payload: bytes) -> int:
    """The ``t`` of an encoded RobotState, read without decoding it."""
    return msgpack.unpackb(payload)["fields"]["t"]


def write(path, samples, **kw) -> None:
    """``samples``: (key, payload, encoding, log_time_ns)."""
    with McapSink(path, **kw) as sink:
        for key, payload, encoding, t in samples:
            sink.write(key, payload, encoding, t)


def two_part_series(folder: Path) -> Path:
    """``r.mcap`` (RobotState seqs 0..10 at 10 Hz, log times 1 s to 2 s) and ``r.1.mcap`` (seqs
    20 and 21 and one Action, at about 3 s); returns the first."""
    first = folder / "r.mcap"
    write(first, [(STATE, state(s), RobotState.encoding(), 10**9 + s * 10**8) for s in range(0, 11)])  # 10 Hz for 1 s
    write(folder / "r.1.mcap", [(STATE, state(s), RobotState.encoding(), 3 * 10**9 + s) for s in (20, 21)]
          + [(ACTION, encode(Action(u=np.zeros(4))), Action.encoding(), 3 * 10**9 + 5)])
    return first


def cut_in_half(folder: Path) -> tuple[Path, Path]:
    """``full.mcap`` (200 RobotStates in chunks of 2 KB) and ``cut.mcap``, its first half, as a
    SIGKILL leaves a file: no summary, a chunk half written."""
    full = folder / "full.mcap"
    write(full, [(STATE, state(s), RobotState.encoding(), 10**9 + s) for s in range(200)], chunk_size=2048, compression="none")
    data = full.read_bytes()
    cut = folder / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    return full, cut
