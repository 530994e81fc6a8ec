"""A clock a test moves by hand: ``clock()`` reads it, ``clock.sleep(s)`` (or ``clock.t = ...``) moves it."""


class Clock:
    def __init__(self, t: float = 0.0):
        self.t = t

    def __call__(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        assert s >= 0, s
        self.t += s
