"""Low-rate streams reach late joiners: a publisher with ``history`` (zenoh.ext AdvancedPublisher)
and reliable subscriptions (AdvancedSubscriber) lose no first messages."""

from __future__ import annotations

import json

import pytest

from common import messages as m
from common.bus import Bus, BusConfig
from tests.conftest import wait_for

pytestmark = pytest.mark.process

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


def _lose_first(monkeypatch, n: int) -> None:
    """Perform the loss: the first ``n`` samples of each key never reach the subscription, as when
    the transport drops a non-blocking put (zenoh.ext then takes sample n as the publisher's start,
    and neither recovers nor counts what came before)."""
    from common.bus import Subscription

    real, seen = Subscription._on_sample, {}

    def lossy(self, sample):
        key = str(sample.key_expr)
        seen[key] = seen.get(key, 0) + 1
        if seen[key] > n:
            real(self, sample)

    monkeypatch.setattr(Subscription, "_on_sample", lossy)


def _first_lost(bus_port, key: str, *, from_start: bool, history: int = 8) -> tuple[list[int], object]:
    """A subscriber up before a new publisher of ``key`` (like veg demo record's recorder), 6
    messages, then 4 more once the 6th was handed on."""
    got: list[int] = []
    with Bus(BusConfig(port=bus_port)) as rec, Bus(BusConfig(port=bus_port)) as sim:
        sub = rec.subscribe(key, m.RobotState, lambda s: got.append(s.t), mode="reliable", from_start=from_start)
        pub = sim.publisher(key, m.RobotState, reliable=True, block=False, history=history)
        assert pub.wait_matched(10)
        for t in range(6):
            pub.publish(m.RobotState(t=t))
        assert wait_for(lambda: got[-1:] == [5], timeout=10), got
        for t in range(6, 10):
            pub.publish(m.RobotState(t=t))
        assert wait_for(lambda: got[-1:] == [9], timeout=10), got
        sub.drain()
        return got, sub.stats


def test_a_from_start_subscription_fetches_what_was_lost_before_the_first_sample(bus_port, monkeypatch):
    _lose_first(monkeypatch, 2)
    got, stats = _first_lost(bus_port, KEY + "/a", from_start=False)
    assert got == list(range(2, 10)) and stats.missed == 0, got  # the defect: lost, and nothing counted it
    got, stats = _first_lost(bus_port, KEY + "/b", from_start=True)
    assert got == list(range(10)) and (stats.fetched, stats.missed) == (2, 0), (got, stats)  # fetched from the cache, in order


def test_what_the_cache_no_longer_holds_stays_lost(bus_port, monkeypatch):
    _lose_first(monkeypatch, 5)
    got, stats = _first_lost(bus_port, KEY, from_start=True, history=3)  # when 5 arrives the cache holds 3, 4, 5
    assert got == list(range(3, 10)) and stats.fetched == 2, (got, stats)


def test_from_start_needs_history(bus):
    with pytest.raises(ValueError, match="from_start needs history"):
        bus.subscribe(KEY, m.RobotState, lambda s: None, mode="reliable", history=False, from_start=True)
