"""Every service's remote procedures, declared once and used by both sides.

A :class:`Procedure` names its key (``veg/<rig>/@rpc/<service>/<name>``), its request and
reply types, the errors it raises on purpose (matched by class on the caller's side, never
by a type-name string) and whether it changes state (``once``: the bus runs it at most once
per request id and answers a repeat with the first reply). A service serves its table with
:meth:`common.bus.Bus.serve_procedure`; a client calls it with
:meth:`common.bus.Bus.call_procedure`::

    rt.bus.serve_procedure(rig, SIM.step, svc.step)                      # the sim
    state = bus.call_procedure(rig, SIM.step, StepRequest(u=u), timeout=5.0)   # a client

A declared error raised by the remote handler reaches the caller as that class (and as a
:class:`~common.errors.RemoteError`): ``except NoEpisode`` works across processes. Light:
no Zenoh here.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass

from common import keys
from common.errors import RemoteError
from common.messages import Empty, EpisodeStatus, HandState, Message, RenderRequest, ResetRequest, RGBDFrame, RobotState, StepRequest


@dataclass(frozen=True)
class Procedure:
    """One procedure of a service (``service`` and ``name`` are filled in by :class:`Procedures`)."""

    request: type[Message]
    reply: type[Message] | tuple[type[Message], ...]
    once: bool = False  # changes state: run at most once per request id
    errors: tuple[type[Exception], ...] = ()  # raised on purpose; the caller gets these classes back
    help: str = ""
    service: str = ""
    name: str = ""

    def key(self, rig: str) -> str:
        return keys.rpc(rig, self.service, self.name)

    @property
    def replies(self) -> tuple[type[Message], ...]:
        return self.reply if isinstance(self.reply, tuple) else (self.reply,)

    def check_request(self, request: Message) -> None:
        if not isinstance(request, self.request):
            raise TypeError(f"{self.service}.{self.name} takes {self.request.__name__}, got {type(request).__name__}")

    def check_reply(self, reply: object) -> None:
        if not isinstance(reply, self.replies):
            names = " | ".join(c.__name__ for c in self.replies)
            raise TypeError(f"{self.service}.{self.name} answers {names}, its handler returned {type(reply).__name__}")

    def remote(self, e: RemoteError) -> RemoteError:
        """``e`` as the declared error class its ``kind`` names (still a RemoteError); ``e`` itself otherwise."""
        for cls in self.errors:
            if e.kind == cls.__name__:
                err = _remote_class(cls)(str(e))
                err.key, err.kind, err.text = e.key, e.kind, e.text
                return err
        return e


_REMOTE: dict[type, type] = {}


def _remote_class(cls: type[Exception]) -> type:
    """``cls`` and :class:`RemoteError` at once: ``except NoEpisode`` and ``except RemoteError`` both catch it."""
    if cls not in _REMOTE:
        _REMOTE[cls] = type(f"Remote{cls.__name__}", (cls, RemoteError), {"__init__": Exception.__init__, "__module__": __name__})
    return _REMOTE[cls]


class Procedures:
    """A service's table of procedures: ``SIM.reset``, ``SIM.step``, ...; iterable."""

    def __init__(self, service: str, **procedures: Procedure):
        keys.rpc("robot", service, "x")  # a valid service name
        self.service = service
        self._all = {n: dataclasses.replace(p, service=service, name=n) for n, p in procedures.items()}
        for n, p in self._all.items():
            keys.rpc("robot", service, n)
            setattr(self, n, p)

    def __iter__(self) -> Iterator[Procedure]:
        return iter(self._all.values())

    def __getitem__(self, name: str) -> Procedure:
        return self._all[name]


# --------------------------------------------------------------------------- errors raised on purpose


class NoEpisode(LookupError):
    """Asked for a render or a step before any reset: nothing to show yet (callers may retry)."""


class EpisodeOver(LookupError):
    """Asked for a step after the episode's last one: reset first."""


# --------------------------------------------------------------------------- the tables

SIM = Procedures(
    "sim",
    reset=Procedure(ResetRequest, (RobotState, HandState), once=True, errors=(ValueError,),
                    help="start an episode of a task (robot rigs answer RobotState, the demo rig HandState)"),
    step=Procedure(StepRequest, RobotState, once=True, errors=(NoEpisode, EpisodeOver, ValueError), help="apply one action (robot rigs)"),
    demo_step=Procedure(Empty, HandState, once=True, errors=(NoEpisode, EpisodeOver, ValueError), help="one step of the demonstration (demo rig)"),
    render=Procedure(RenderRequest, RGBDFrame, errors=(NoEpisode, ValueError), help="render one camera now"),
    status=Procedure(Empty, EpisodeStatus, help="where the episode stands"),
)

REPLAY = Procedures(
    "replay",
    pause=Procedure(Empty, Empty, help="hold the replay where it is (veg replay --pause starts it held)"),
    resume=Procedure(Empty, Empty, help="go on replaying from where it was held"),
)
