"""The bookkeeping of samples lost before a publisher's first received one (common.first_samples)."""

import threading

import pytest

from common.first_samples import MAX_ATTEMPTS, FirstFetch, NewSources

pytestmark = pytest.mark.unit


def test_only_a_new_sources_first_sample_past_zero_means_a_loss():
    seen = NewSources()
    assert seen.lost_before(("a", 1), 0) is False  # its number 0: nothing before it
    assert seen.lost_before(("a", 1), 5) is False  # not its first any more
    assert seen.lost_before(("b", 1), 3) is True  # 0, 1, 2 went missing
    assert seen.lost_before(("b", 1), 4) is False
    assert seen.lost_before(("b", 2), 1) is True  # another publisher of the same session


def test_new_sources_tell_one_thread_only_of_a_loss():
    seen, said = NewSources(), []
    threads = [threading.Thread(target=lambda: said.append(seen.lost_before("p", 7))) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(said) == [False] * 7 + [True]


def test_a_fetch_asks_for_what_is_missing_and_keeps_only_that():
    f = FirstFetch("k", "p", 4)
    assert f.wanted() == "0..3" and f.attempts == 1
    assert f.add(2, "s2", 20) and f.add(0, "s0", 21)
    assert not f.add(2, "again", 22)  # a duplicate
    assert not f.add(4, "s4", 23) and not f.add(9, "s9", 23) and not f.add(-1, "x", 23)  # not before the first
    assert f.missing() == [1, 3]
    assert f.wanted() == "1..3"  # the range that covers what is still missing
    assert f.add(3, "s3", 24)
    assert f.take() == [(21, "s0"), (20, "s2"), (24, "s3")]  # in sequence order, with their receive times
    assert not f.add(1, "late", 30) and f.missing() == [1]  # a reply after take is ignored


def test_a_fetch_stops_asking_when_complete_or_after_its_attempts():
    f = FirstFetch("k", "p", 1)
    assert f.wanted() == "0..0"
    f.add(0, "s0", 1)
    assert f.wanted() is None  # complete
    g = FirstFetch("k", "p", 2)
    assert [g.wanted() for _ in range(MAX_ATTEMPTS + 1)] == ["0..1"] * MAX_ATTEMPTS + [None]
    with pytest.raises(ValueError, match="first_sn 0"):
        FirstFetch("k", "p", 0)


def test_a_fetch_waits_for_its_query_to_end():
    f = FirstFetch("k", "p", 3)
    f.wanted()
    assert not f.wait(0.01)
    threading.Timer(0.05, f.done).start()
    assert f.wait(5)
    f.wanted()  # the next query: waits again
    assert not f.wait(0.01)
