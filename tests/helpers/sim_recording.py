"""A SimClient wrapper for the chain tests: keeps the simulator's last reply."""

from __future__ import annotations


class Recording:
    """A SimClient that keeps the simulator's last reply (``last``)."""

    def __init__(self, worker):
        self.worker, self.last = worker, None

    def reset(self, *a):
        self.last = self.worker.reset(*a)
        return self.last

    def step(self, u):
        self.last = self.worker.step(u)
        return self.last
