"""Missing header sequence numbers, counted per key (the recorder's stats, ``veg info``)."""

from __future__ import annotations

MAX_PENDING = 100_000  # missing seqs remembered per key, so that one arriving late can be taken off the count


class GapCounter:
    """Missing sequence numbers per key: a jump from seq 4 to seq 9 is 4 missing. One of them that
    arrives later (recovered from the publisher's history after newer ones) is taken off again, so
    the count is of what is missing at the end. A seq that goes back and was not missing (a restarted
    publisher numbers from 0 again) starts afresh, missing nothing.

    ``from_start``: every key's publisher was started after the counting began (``veg demo
    record``), so its first seq should be 0: a first seq of 3 is 3 missing. Otherwise the first
    seq of a key is only a baseline (a recorder that joins running streams misses nothing)."""

    def __init__(self, from_start: bool = False) -> None:
        self.from_start = from_start
        self.last: dict[str, int] = {}
        self.by_key: dict[str, int] = {}
        self._pending: dict[str, set[int]] = {}

    def see(self, key: str, seq: int | None) -> int:
        """Count ``seq`` on ``key``; returns how many were missing just before it (0 for a late one)."""
        if seq is None:
            return 0
        last = self.last.get(key, -1 if self.from_start else None)
        pending = self._pending.setdefault(key, set())
        if last is not None and seq <= last:
            if seq in pending:  # a missing one, late: no longer missing
                pending.discard(seq)
                self.by_key[key] -= 1
                return 0
            pending.clear()  # a restarted publisher (or a repeat): afresh
            self.last[key] = seq
            return 0
        self.last[key] = seq
        missing = seq - last - 1 if last is not None and seq > last + 1 else 0
        if missing:
            self.by_key[key] = self.by_key.get(key, 0) + missing
            if len(pending) + missing <= MAX_PENDING:
                pending.update(range(last + 1, seq))
        return missing

    @property
    def total(self) -> int:
        return sum(self.by_key.values())
