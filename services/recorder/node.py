"""Recording and replay logic, free of Zenoh: the wiring hands samples in and takes them out."""

from __future__ import annotations

import collections
import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import zenoh  # only for key-expression matching of the topic filter, no session

from common import keys
from common.recording.channel import UNDECODABLE, VIEW_PREFIX
from common.recording.gaps import GapCounter
from common.recording.reader import channels, cut_off, read_series
from common.recording.series import next_in_series, series
from common.recording.sink import McapSink
from common.views.convert import has_views
from common.samples import RawSample
from common.config import to_metadata
from common.messages import REGISTRY, DecodeError, decode, schema_of_encoding
from common.workers import next_item
from services.recorder.config import RecorderConfig, ReplayConfig

log = logging.getLogger("veg.recorder")
# s: the chunk in progress is written out at least this often (by log time while messages flow, and
# when the queue idles), so a SIGKILL loses about a second of every stream, not a 4 MiB chunk
FLUSH_S = 1.0
# A recorder restarted within RESUME_S of its predecessor's last flush (a supervisor's restart) skips, for its
# first SKIP_S, the messages it is handed that its predecessor had already flushed: the publishers' histories
# (zenoh.ext) hand a late joiner what they hold, the frames before the kill included.
RESUME_S = 120.0
SKIP_S = 15.0
RECENT = 160  # per key, the (stamp, seq) of the messages last written that a successor may be handed again (a frame history: 125)


def flushed_path(out: str | Path) -> Path:
    """Where a recorder notes, at each flush, the (header stamp, seq) of the messages per key it has written
    out last (its series' ``.flushed.json``). Not the newest stamp alone: a robot episode's frames are stamped
    in simulated time from its reset, so the next episode's first frames can be stamped before the last one's."""
    out = Path(out)
    return out.with_name(out.name + ".flushed.json")


class RecorderNode:
    """Writes the samples it is handed to an MCAP file, on a writer thread of its own.

    :meth:`on_sample` never blocks: a sample waits in a queue bounded in messages
    (``queue``) and in bytes (``queue_mb``); beyond either it is dropped and counted, and
    a sample larger than ``max_message_mb`` is refused and counted as oversized. The
    writer records each payload under the schema its Zenoh encoding names only if it
    decodes as one; any other payload goes on the channel ``@undecodable/<key>``, counted.
    Missing header sequence numbers are counted per key (``gaps``; with ``from_start`` also
    those before a key's first message); samples the bus saw missing and could not recover
    are ``missed`` (set by the wiring from its subscriptions). A file that exists is
    never truncated: the recording goes to the next file of its series
    (:func:`common.recording.series.next_in_series`) unless ``overwrite``.
    """

    def __init__(self, config: RecorderConfig, extra_metadata: dict[str, dict[str, str]] | None = None):
        self.config = config
        self.path, self.index = self._target(config)
        meta = {"veg.recorder": {k: v for k, v in to_metadata(config).items() if k != "metadata"}}
        meta["veg.series"] = {"first": config.out, "index": str(self.index)}
        if config.metadata:
            meta["veg.run"] = {str(k): v if isinstance(v, str) else json.dumps(v) for k, v in config.metadata.items()}
        meta.update(extra_metadata or {})
        self._meta = meta
        self._sink = McapSink(self.path, compression=config.compression, chunk_size=config.chunk_size, metadata=meta,
                              overwrite=config.overwrite, flush_every_s=FLUSH_S)
        self.parts = [self.path]  # the files this recorder wrote (--split-mb / --split-s start the next)
        self._before = (0, 0)  # messages and bytes of the parts already finished
        self._views_before = 0
        self._part_started = time.monotonic()
        self._max_bytes = int(config.max_message_mb * 1e6)
        self._queue_bytes_max = int(config.queue_mb * 1e6)
        self._queue: collections.deque[RawSample] = collections.deque()
        self._queued_bytes = 0
        self._cond = threading.Condition()
        self._closed = False
        self.dropped = 0  # queue full (messages or bytes)
        self.oversized = 0
        self.excluded = 0  # matched by an ``exclude`` expression
        self._exclude = [zenoh.KeyExpr(e) for e in config.exclude]
        self._excluded: dict[str, bool] = {}
        self.undecodable: dict[str, int] = {}
        self.gaps = GapCounter(from_start=config.from_start and self.index == 0)  # a restarted recorder's part starts mid-stream
        self.view_errors = 0  # messages recorded whose Foxglove views could not be made
        self.missed = 0  # samples the bus saw missing from AdvancedPublishers and could not recover (set by the wiring)
        self.error: BaseException | None = None
        self.on_error: Callable[[BaseException], None] | None = None
        self._warned: dict[str, float] = {}
        self.started = time.monotonic()
        self._recent: dict[str, collections.deque] = {}  # per key the (stamp, seq) of the last RECENT messages written
        self._flushes = 0
        self._resume = self._predecessor() if self.index and not config.overwrite else {}
        self.skipped = 0  # messages the predecessor had flushed, handed over again from publishers' histories
        self.repeated = 0  # messages already written, handed over again (same key, header stamp and seq)
        self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)
        self._thread.start()

    @staticmethod
    def _target(config: RecorderConfig) -> tuple[Path, int]:
        out = Path(config.out)
        if config.overwrite:
            for part in series(out)[1:]:
                log.warning("--overwrite: deleting %s of the series of %s", part, out)
                part.unlink()
            return out, 0
        path, index = next_in_series(out)
        if index:
            log.warning("%s exists: recording to %s, the next file of its series (a recording is never overwritten)", out, path)
            before = series(out)[-1]
            if cut_off(before):
                log.warning("%s was cut off (no summary): `veg recover %s OUT` makes a complete copy", before, before)
        return path, index

    def _predecessor(self) -> dict[str, set[tuple[int, int]]]:
        """Per key the (stamp, seq) a recorder of this series flushed last, if it did so within RESUME_S (a restart)."""
        p = flushed_path(self.config.out)
        try:
            got = json.loads(p.read_text())
            age = time.time() - float(got["written_at"])
            recent = {str(k): {(int(a), int(b)) for a, b in v} for k, v in got["recent"].items()}
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            return {}
        if not 0 <= age <= RESUME_S:
            return {}
        log.info("restarted %.1f s after the last flush of %s: messages it had written are not recorded again", age, got.get("file", "?"))
        return recent

    def _note_flushed(self) -> None:
        """After a flush: the newest stamps written out, for a restarted successor (write, then rename)."""
        self._flushes = self._sink.flushes
        p = flushed_path(self.config.out)
        tmp = p.with_name(p.name + ".tmp")
        try:
            recent = {**{k: sorted(v) for k, v in self._resume.items()}, **{k: list(v) for k, v in self._recent.items()}}
            tmp.write_text(json.dumps({"written_at": time.time(), "file": str(self.path), "recent": recent}))
            tmp.replace(p)
        except OSError as e:  # the recording itself goes on
            self._warn("flushed", f"could not write {p}: {e}")

    def patterns(self) -> list[str]:
        """What the recorder subscribes to: ``topics``, else every rig's streams."""
        return list(self.config.topics) or [keys.rig_streams(rig) for rig in self.config.rigs]

    def excluded_key(self, key: str) -> bool:
        """Whether an ``exclude`` expression matches ``key`` (remembered per key)."""
        hit = self._excluded.get(key)
        if hit is None:
            k = zenoh.KeyExpr(key)
            hit = self._excluded[key] = any(e.includes(k) for e in self._exclude)
        return hit

    # Runs on the subscription's thread: queue only, never block.
    def on_sample(self, sample: RawSample) -> None:
        if self._exclude and self.excluded_key(sample.key):
            self.excluded += 1
            return
        n = len(sample.payload)
        if n > self._max_bytes:
            self.oversized += 1
            self._warn("oversized", f"not recording a {n / 1e6:.1f} MB message on {sample.key}: larger than --max-message-mb {self.config.max_message_mb:g} ({self.oversized} so far)")
            return
        with self._cond:
            if self._closed or len(self._queue) >= self.config.queue or self._queued_bytes + n > self._queue_bytes_max:
                self.dropped += 1
                full = True
            else:
                self._queue.append(sample)
                self._queued_bytes += n
                self._cond.notify()
                full = False
        if full:
            self._warn("dropped", f"queue full ({self.config.queue} messages / {self.config.queue_mb:g} MB): dropped a message on {sample.key} ({self.dropped} so far)")

    def _run(self) -> None:
        while True:
            with self._cond:
                if not self._queue and not self._closed:  # idle: the chunk in progress goes out within FLUSH_S
                    self._cond.wait(FLUSH_S)
                    idle = not self._queue and not self._closed
                else:
                    idle = False
                if not idle:
                    sample = next_item(self._cond, self._queue, lambda: self._closed)
                    if sample is None:
                        return
                    self._queued_bytes -= len(sample.payload)
            if idle:
                self._sink.flush()
                if self._sink.flushes != self._flushes:
                    self._note_flushed()
                continue
            try:
                self._write(sample)
                self._after_write()
            except Exception as e:  # noqa: BLE001 - a failed write (disk full, say) ends the recording
                log.exception("writing %s failed", self.path)
                self.error = e
                with self._cond:
                    self._closed = True
                    self.dropped += len(self._queue)
                    self._queue.clear()
                if self.on_error:
                    self.on_error(e)
                return

    def _write(self, sample: RawSample) -> None:
        parsed = schema_of_encoding(sample.encoding)
        cls = REGISTRY.get(parsed[0]) if parsed else None
        problem = ""
        if cls is None:
            problem = f"encoding {sample.encoding!r} names no veg message"
        elif parsed[1] != cls.VERSION:
            problem = f"encoding {sample.encoding!r}: version {parsed[1]}, expected {cls.VERSION}"
        else:
            try:
                msg = decode(sample.payload, cls, key=sample.key)
            except DecodeError as e:
                problem = str(e)
        if problem:
            self.undecodable[sample.key] = self.undecodable.get(sample.key, 0) + 1
            self._warn("undecodable", f"{sample.key}: {problem}: recorded on {UNDECODABLE}{sample.key} ({sum(self.undecodable.values())} so far)")
            self._sink.write_undecodable(sample.key, sample.payload, sample.encoding, sample.recv_ns)
            return
        stamp, seq = msg.header.stamp_ns, msg.header.seq
        if self._resume and (stamp, seq) in self._resume.get(sample.key, ()) and time.monotonic() - self.started < SKIP_S:
            self.skipped += 1  # in the file the predecessor flushed
            return
        recent = self._recent.get(sample.key)
        if recent is None:
            recent = self._recent[sample.key] = collections.deque(maxlen=RECENT)
        if seq and (int(stamp), int(seq)) in recent:  # handed over twice (a publisher's history after a lost link): in the file once
            self.repeated += 1
            return
        self.gaps.see(sample.key, seq)
        self._sink.write(sample.key, sample.payload, sample.encoding, sample.recv_ns, stamp)
        recent.append((int(stamp), int(seq)))
        if self.config.views and has_views(cls.SCHEMA):
            try:
                self._sink.write_views(sample.key, msg, sample.recv_ns, self.config.view_images)
            except (ValueError, TypeError) as e:  # a message that decodes but cannot be drawn: counted, the recording goes on
                self.view_errors += 1
                self._warn("views", f"{sample.key}: no Foxglove view of this message ({type(e).__name__}: {e}; {self.view_errors} so far)")

    def _after_write(self) -> None:
        if self._sink.flushes != self._flushes:
            self._note_flushed()
        self._maybe_split()

    def _maybe_split(self) -> None:
        """Finish this file and go on in the next of its series once ``split_mb`` or ``split_s`` is reached."""
        c = self.config
        if not ((c.split_mb and self._sink.bytes >= c.split_mb * 1e6) or (c.split_s and time.monotonic() - self._part_started >= c.split_s)):
            return
        self._sink.add_metadata("veg.recorder.part", {"messages": str(self._sink.messages), "reason": "split"})
        self._sink.close()
        self._before = (self._before[0] + self._sink.messages, self._before[1] + self._sink.bytes)
        self._views_before += self._sink.views
        self.path, self.index = next_in_series(Path(c.out))
        meta = {**self._meta, "veg.series": {"first": c.out, "index": str(self.index)}}
        self._sink = McapSink(self.path, compression=c.compression, chunk_size=c.chunk_size, metadata=meta, flush_every_s=FLUSH_S)
        self.parts.append(self.path)
        self._flushes = 0
        self._part_started = time.monotonic()
        log.info("recording goes on in %s (split)", self.path)

    def _warn(self, kind: str, text: str) -> None:
        now = time.monotonic()
        if now - self._warned.get(kind, -1e9) > 5.0:
            self._warned[kind] = now
            log.warning("%s", text)

    @property
    def messages(self) -> int:
        return self._before[0] + self._sink.messages

    def stats(self) -> dict[str, float]:
        secs = max(time.monotonic() - self.started, 1e-9)
        written = self._before[1] + self._sink.bytes
        return {"messages": self.messages, "mb": round(written / 1e6, 1), "mb_s": round(written / 1e6 / secs, 1),
                "dropped": self.dropped, "oversized": self.oversized, "undecodable": sum(self.undecodable.values()), "gaps": self.gaps.total,
                "missed": self.missed, "views": self._sink.views + self._views_before, **({"skipped_flushed": self.skipped} if self.skipped else {}), **({"repeated": self.repeated} if self.repeated else {}), **({"view_errors": self.view_errors} if self.view_errors else {}), **({"excluded": self.excluded} if self._exclude else {})}

    def close(self, final: dict | None = None) -> dict:
        """Write what is queued, then the stats (``final``, else :meth:`stats`) as metadata
        ``veg.recorder.stats`` (with ``gaps_by_key``), and finish the file; returns the stats."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if threading.current_thread() is not self._thread:
            self._thread.join()
        stats = dict(final or self.stats())
        # Counted while the queue was written out, after ``final`` was taken: the closing line and
        # the per-key lists must agree (a recorder stopped mid-stream said 37 missing of 3,019).
        stats["messages"] = self.messages
        stats["gaps"] = self.gaps.total
        stats["undecodable"] = sum(self.undecodable.values())
        meta = {k: json.dumps(v) for k, v in stats.items()}
        meta["gaps_by_key"] = json.dumps(self.gaps.by_key)
        meta["undecodable_by_key"] = json.dumps(self.undecodable)
        if not self._sink.closed:
            self._sink.add_metadata("veg.recorder.stats", meta)
            self._sink.close()
        flushed_path(self.config.out).unlink(missing_ok=True)  # a finished recording: no successor to tell
        return stats


@dataclass
class ReplayStats:
    messages: int = 0
    loops: int = 0


class Player:
    """Plays a recording (and the rest of its series) back through ``publish(key, payload,
    encoding)``, paced by log time. Payloads recorded as undecodable are not replayed."""

    def __init__(self, config: ReplayConfig):
        if not Path(config.file).is_file():
            raise ValueError(f"no such recording: {config.file}")
        self.config = config
        self.files = series(config.file)
        self._filters = [zenoh.KeyExpr(t) for t in config.topics]
        self._remaps = config.remaps()
        self.stats = ReplayStats()
        self.running = threading.Event()  # cleared: held (--pause, pause()); the log-time clock stops with it
        if not config.pause:
            self.running.set()

    def keys(self) -> list[str]:
        """The (remapped) keys the recording will publish on."""
        return list(dict.fromkeys(self._remap(key) for f in self.files for key, _ in channels(f) if self._wanted(key)))

    def _wanted(self, key: str) -> bool:
        if key.startswith(("@", VIEW_PREFIX)):  # @undecodable/, veg rerun's @rerun/ (no bus keys); Foxglove views
            return False
        return not self._filters or any(f.intersects(zenoh.KeyExpr(key)) for f in self._filters)

    def _remap(self, key: str) -> str:
        key = keys.remap_rig(key, self.config.rig) if self.config.rig else key
        for old, new in self._remaps:
            if key == old or key.startswith(old + "/"):
                return new + key[len(old):]
        return key

    def pause(self) -> None:
        """Hold the replay where it is (from any thread): nothing goes out until :meth:`resume`."""
        self.running.clear()

    def resume(self) -> None:
        self.running.set()

    def run(self, publish: Callable[[str, bytes, str], None], stop: threading.Event | None = None) -> ReplayStats:
        stop = stop or threading.Event()
        while not stop.is_set():
            t0_log = first_ns = None
            t0_wall = time.monotonic()
            for rec in read_series(self.config.file):
                if stop.is_set():
                    break
                first_ns = rec.log_time_ns if first_ns is None else first_ns
                if not self._wanted(rec.key):
                    continue
                # --start-s: skip the recording's first seconds (log times in a file are nearly, not strictly, in order)
                if self.config.start_s and rec.log_time_ns < first_ns + self.config.start_s * 1e9:
                    continue
                if not self.running.is_set():  # held: wait, then go on as if no time had passed
                    held = time.monotonic()
                    while not self.running.wait(0.1):
                        if stop.is_set():
                            break
                    if stop.is_set():
                        break
                    t0_wall += time.monotonic() - held
                if not self.config.fast:
                    if t0_log is None:
                        t0_log = rec.log_time_ns
                    due = t0_wall + (rec.log_time_ns - t0_log) / 1e9 / self.config.rate
                    delay = due - time.monotonic()
                    if delay > 0 and stop.wait(delay):
                        break
                publish(self._remap(rec.key), rec.payload, rec.encoding)
                self.stats.messages += 1
            self.stats.loops += 1
            if not self.config.loop:
                break
        return self.stats
