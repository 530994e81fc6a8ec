"""The controller's exceptions, light (no scipy, no bus): flag checks and callers import them cheaply."""

from __future__ import annotations


class EnvLost(RuntimeError):
    """An env's worker went away (its process died): the rollout it was running is redone elsewhere."""

    def __init__(self, worker: str, why: str = "lost"):
        super().__init__(f"simulator worker {worker} {why}")
        self.worker = worker


class BadState(ValueError):
    """A simulator answered a state that cannot be used (non-finite values): names the worker."""
