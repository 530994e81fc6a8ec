"""Low-rate streams reach late joiners: a publisher with ``history`` (zenoh.ext AdvancedPublisher)
and reliable subscriptions (AdvancedSubscriber) lose no first messages."""

from __future__ import annotations

import json

from common import messages as m
from common.bus import Bus, BusConfig
from tests.conftest import wait_for

KEY = "veg/robot/sim/robot/state"


def _burst(bus_port: int, procs, history: int) -> list[list[int]]:
    """The defect's way: two subscriber processes up, a new publisher waits for a match and sends
    10 messages at once. Without history the second subscriber often missed the burst (its
    declaration had not reached the new session yet)."""
    subs = [procs.start("-m", "tests.helpers.count_sub", KEY, "10", "4") for _ in range(2)]
    for p in subs:
        assert p.stdout.readline().strip() == "ready"
    with Bus(BusConfig(port=bus_port)) as bus:  # a new session and publisher, like a just-started service
        pub = bus.publisher(KEY, m.RobotState, reliable=True, block=False, history=history)
        assert pub.wait_matched(10)
        for t in range(10):
            pub.publish(m.RobotState(t=t))
        outs = [p.communicate(timeout=30)[0] for p in subs]
    return [json.loads(o.strip().splitlines()[-1]) for o in outs]


def test_a_new_publishers_first_messages_reach_every_subscriber(bus_port, procs):
    for _ in range(5):  # the defect showed in 5 runs of 8 (here in about half the runs)
        got = _burst(bus_port, procs, history=16)
        assert got == [list(range(10))] * 2, got
        procs.close()
        procs.procs.clear()


def test_a_late_subscriber_gets_the_history(bus, bus_port):
    pub = bus.publisher(KEY, m.RobotState, reliable=True, block=False, history=4)
    for t in range(6):
        pub.publish(m.RobotState(t=t))
    with Bus(BusConfig(port=bus_port)) as late:  # joins after the messages were sent
        got: list[int] = []
        sub = late.subscribe(KEY, m.RobotState, lambda s: got.append(s.t), mode="reliable")
        assert wait_for(lambda: len(got) >= 4, timeout=10), got
        pub.publish(m.RobotState(t=6))
        assert wait_for(lambda: got[-1:] == [6], timeout=10)
        sub.drain()
    assert got == [2, 3, 4, 5, 6], got  # the last 4 from the cache, then live, no duplicate
