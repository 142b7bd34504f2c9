"""Publishers met again: a rig's zenoh session lost and back (an outage past zenoh's lease).

When a rig comes back after such an outage, zenoh-ext fetches what each of its publishers sent
meanwhile from that publisher's cache, one query per publisher. Each stream then comes back in
its own order, but not in the order the rig put them among each other: recovered poses of the
next episode can arrive before its ``episode_start`` event and land in the file of the episode
before it, or an episode's last poses after the event, in the next one's.

:class:`PublisherWatch` follows the liveliness tokens every advanced publisher declares
(``publisher_detection``: ``<key>/@adv/pub/<zid>/<eid>/...``), and :class:`HeldSamples` puts
the streams back in order:

- a token lost: that publisher's samples are held from now on;
- its token back: the recorder asks its cache for its newest sample (``_max=1``); the
  publisher has caught up once the recorder has that one;
- held samples are written in put order as far as the publishers still catching up have come
  (a watermark over the zenoh timestamps: no sample of a stream can come before its latest
  one): a sample of the streams that steer the files (events, SceneInfo) once every stream has
  come that far, any other once the steering streams have (files follow the steering samples;
  the other streams need no order among themselves); all of them once every publisher has
  caught up. Memory holds the skew between the streams' catching up, not the outage;
- a publisher still not caught up :data:`CATCH_UP_S` after its token came back (zenoh-ext did
  not bring it all) is fetched from its cache by the recorder itself, from the first sample it
  lacks; one whose token did not come back within :data:`SETTLE_S` of its rig's others (it
  was undeclared, not cut off) is waited for no longer.

A publisher met for the first time after the recorder started (a rig started later, or one the
recorder meets only once its link comes up) is held while the recorder fetches what its cache
holds already: zenoh-ext's late-publisher history drops those samples when a live one comes
first (docs/hosts.md), so a recorder that met a rig in mid-episode got only a leading gap record
for them. Meanwhile *every* live sample is held, not only that publisher's (its cache may hold
an ``episode_start`` older than any of them, and a rig's publishers are met one token at a
time), and all go out merged in put order once the cache has answered, as at the start. Of
the answer only what did not come live is taken (``HeldSamples._settle``): the cache answers
with all the rig put until the query, while other keys' samples put before that may still be
on their way.

Also: no sample of a key is written while older ones of it are held, whoever sent it (a
replaced publisher's successor waits behind what is held of it), so each stream is written in
its own order.

Held samples are in memory (the crash bound grows by the time they wait there, while they are
also in the rig's cache), at most :data:`HOLD_BYTES` of payload: beyond it the earliest are
written whether it is their turn or not, and counted (``RecordResult.early``). All are written
when the recorder stops.
"""

from __future__ import annotations

import heapq
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass

from teleop_aog.recorder.delivery import fetch_history

#: How long after a rig's first token came back its other lost publishers are waited for, s
#: (on a loaded machine a rig's tokens can come back more than a second apart).
SETTLE_S = 5.0
#: How long a publisher back may take to catch up through zenoh-ext before the recorder fetches
#: the rest from its cache itself, s.
CATCH_UP_S = 5.0
#: The most payload bytes held: beyond it the earliest held samples are written whether or not
#: it is their turn (counted): a camera's backlog ahead of the events on the rig's link would
#: otherwise wait in memory for as long as the link takes to carry it.
HOLD_BYTES = 16_000_000
#: The token key's part between a data key and the publisher's session id and entity id.
TOKEN_INFIX = "/@adv/pub/"

Publisher = tuple[str, int]  # (zenoh session id as hex, entity id): a sample's source_info.source_id


def publisher_of_token(token: str) -> tuple[str, Publisher] | None:
    """``(data key, (zid, eid))`` of an advanced publisher's liveliness token key, else None."""
    key, sep, rest = token.partition(TOKEN_INFIX)
    parts = rest.split("/")
    if not sep or not key or len(parts) < 2 or not parts[1].isdigit():
        return None
    return key, (parts[0], int(parts[1]))


def publisher_of(info) -> Publisher | None:
    """The ``(zid, eid)`` of a zenoh sample's ``source_info`` (None for None)."""
    if info is None:
        return None
    source = info.source_id
    return str(source.zid), int(source.eid)


def publisher_of_sample(sample) -> Publisher | None:
    """The ``(zid, eid)`` that put ``sample`` (None without a ``source_info``)."""
    return publisher_of(sample.source_info)


@dataclass
class _Lost:
    key: str
    last_sn: int  # the newest source sn the recorder has of it (written or held); -1: none
    last_ns: int | None = None  # the put time of the newest one held (None: none held yet)
    newest_sn: int | None = None  # its cache's newest sn when its token came back (None: not back)
    back_at: float | None = None  # when its token came back (time.monotonic())
    met: bool = False  # met after the start: none of its samples goes out before its cache is fetched
    first_live_sn: int | None = None  # the first sample held that came live (not from its cache)
    fetched: list | None = None  # a met publisher's cache, fetched and not settled yet: (sn, entry)
    fetched_at: float = 0.0  # when (time.monotonic())

    @property
    def caught_up(self) -> bool:
        return self.newest_sn is not None and self.last_sn >= self.newest_sn


def _mark(pending: list[_Lost]) -> float:
    """How far (put time, ns) all of ``pending`` have come: the earliest of their latest held
    samples; -inf if one has brought nothing yet, +inf for none."""
    if any(lost.last_ns is None for lost in pending):
        return float("-inf")
    return min((lost.last_ns for lost in pending), default=float("inf"))


class HeldSamples:
    """The samples of lost publishers, released in put order (module docstring). Entries are
    tuples whose first item is the put order, the put time in ns first
    (:func:`recorder.record._put_order`). Not thread-safe: the intake's lock guards it."""

    def __init__(self, steering: tuple[str, ...] = (), limit_bytes: int = HOLD_BYTES) -> None:
        self._steering = steering  # the key endings whose samples steer the files (events, SceneInfo)
        self._limit = limit_bytes
        self._heap: list = []  # (put order, n, entry): n keeps equal orders from comparing entries
        self._pushed = 0
        self.bytes = 0  # the payload bytes held
        self.early = 0  # samples written before it was known to be their turn (over limit_bytes)
        self._lost: dict[Publisher, _Lost] = {}
        self.keys: dict[str, Publisher] = {}  # key -> the lost publisher on it
        self.per_key: dict[str, int] = {}  # key -> how many of its samples are held
        self._live_ns: dict[str, int] = {}  # zenoh session id -> the put time of its newest live sample held

    def is_lost(self, publisher: Publisher) -> bool:
        return publisher in self._lost

    def lose(self, publisher: Publisher, key: str, last_sn: int, *, met: bool = False) -> None:
        """Hold ``publisher``'s samples on ``key`` from now; ``last_sn``: the newest one written;
        ``met``: a publisher met after the start, whose samples wait for its cache."""
        if publisher not in self._lost:
            self._lost[publisher] = _Lost(key, last_sn, met=met)
            self.keys[key] = publisher

    @property
    def gathering(self) -> bool:
        """Whether a publisher met after the start still has its cache fetched: every live
        sample is held meanwhile (module docstring)."""
        return any(lost.met and not lost.caught_up for lost in self._lost.values())

    def holds(self, key: str) -> bool:
        """Whether samples of ``key`` are held: a later one of the key, whoever sent it, must
        wait behind them (each stream is written in its own order)."""
        return key in self.per_key

    def add(self, publisher: Publisher | None, sn: int, entry: tuple, *, live: bool = True) -> None:
        """Hold one sample (its source ``sn``) of a lost ``publisher``, or of any other behind
        the held samples of its key (:meth:`holds`); ``live``: it came live, not from a cache."""
        heapq.heappush(self._heap, (entry[0], self._pushed, entry))
        self._pushed += 1
        self.bytes += len(entry[2])
        key = entry[1]
        self.per_key[key] = self.per_key.get(key, 0) + 1
        lost = self._lost.get(publisher)
        if live and publisher is not None:
            zid = publisher[0]
            self._live_ns[zid] = max(self._live_ns.get(zid, entry[0][0]), entry[0][0])
            if lost is not None and lost.first_live_sn is None:
                lost.first_live_sn = sn
        if lost is not None and sn > lost.last_sn:
            lost.last_sn, lost.last_ns = sn, entry[0][0]

    def fetched(self, publisher: Publisher, fetched: list[tuple[int, tuple]], now: float) -> None:
        """What the recorder fetched of ``publisher``'s cache (``(sn, entry)`` each). A
        publisher met after the start: held apart until it is known which of them come live
        too (:meth:`_settle`). One lost that did not catch up in time: held with the rest, and
        it is waited for no longer (what its cache no longer had is written down as a gap when
        the stream goes on)."""
        lost = self._lost.get(publisher)
        if lost is None:
            return
        if lost.met and lost.newest_sn is None:
            lost.fetched, lost.fetched_at = fetched, now
            return
        for sn, entry in fetched:
            self.add(publisher, sn, entry, live=False)
        self.give_up(publisher)

    def _settle(self, lost: _Lost, publisher: Publisher, now: float) -> None:
        """Take from a met publisher's fetched cache the samples that only the cache has: the
        ones before its first live sample (one publisher's samples come in order, so every
        later one comes live too; written from the cache they could overtake samples of other
        keys still on their way). With no live sample of it yet, all of them once its
        session's live samples have come past them (any put later would be on the way), or
        once :data:`CATCH_UP_S` has passed. Then it has caught up."""
        fetched = lost.fetched
        if lost.first_live_sn is not None:
            keep = [(sn, entry) for sn, entry in fetched if sn < lost.first_live_sn]
        elif (max((entry[0][0] for _, entry in fetched), default=float("-inf")) <= self._live_ns.get(publisher[0], float("-inf"))
              or now - lost.fetched_at >= CATCH_UP_S):
            keep = fetched
        else:
            return
        lost.fetched = None
        for sn, entry in keep:
            self.add(publisher, sn, entry, live=False)
        lost.newest_sn = lost.last_sn

    def back(self, publisher: Publisher, newest_sn: int | None, now: float) -> bool:
        """``publisher``'s token is back; its cache's newest sn (None: it holds none). True the
        first time it is back since it was lost."""
        lost = self._lost.get(publisher)
        if lost is None or lost.back_at is not None:
            return False
        lost.newest_sn, lost.back_at = (-1 if newest_sn is None else newest_sn), now
        return True

    def give_up(self, publisher: Publisher) -> None:
        """Take ``publisher`` as caught up with what it has (the recorder fetched what it could)."""
        lost = self._lost.get(publisher)
        if lost is not None:
            lost.newest_sn = lost.last_sn

    def forget(self, publisher: Publisher) -> None:
        """Wait for ``publisher`` no longer (gone for good); what was held of it stays in order."""
        lost = self._lost.pop(publisher, None)
        if lost is not None and self.keys.get(lost.key) == publisher:
            del self.keys[lost.key]

    def overdue(self, now: float) -> tuple[list[tuple[Publisher, str, int]], list[Publisher]]:
        """``(to fetch, to forget)``: publishers back :data:`CATCH_UP_S` ago and not caught up,
        each with its key and the first sn it lacks; and publishers not back :data:`SETTLE_S`
        after the first of their session came back."""
        first_back: dict[str, float] = {}
        for (zid, _), lost in self._lost.items():
            if lost.back_at is not None:
                first_back[zid] = min(first_back.get(zid, lost.back_at), lost.back_at)
        fetch = [(p, lost.key, lost.last_sn + 1) for p, lost in self._lost.items()
                 if lost.back_at is not None and not lost.caught_up and now - lost.back_at >= CATCH_UP_S]
        forget = [p for p, lost in self._lost.items()
                  if lost.back_at is None and p[0] in first_back and now - first_back[p[0]] >= SETTLE_S]
        return fetch, forget

    def ready(self, now: float | None = None) -> list:
        """Pop the entries that can be written now, in put order: all of them once every lost
        publisher has caught up (then nothing is held any more); else, from the earliest on,
        a sample that steers the files once every publisher still catching up has come as far,
        and any other once every steering publisher still catching up has (files follow the
        steering samples: the other streams need no order among themselves); none while a
        publisher met after the start has its cache fetched (:attr:`gathering`)."""
        now = time.monotonic() if now is None else now
        for publisher, lost in list(self._lost.items()):
            if lost.fetched is not None:
                self._settle(lost, publisher, now)
        pending = [lost for lost in self._lost.values() if not lost.caught_up]
        if not pending:
            return self.release_all()
        if self.gathering:  # a met publisher's history may come before anything held
            every = steering = float("-inf")
        else:
            every = _mark(pending)
            steering = _mark([lost for lost in pending if lost.key.endswith(self._steering)])
        out = []
        while self._heap:
            order, _, entry = self._heap[0]
            if order[0] > (every if entry[1].endswith(self._steering) else steering):
                if self.bytes <= self._limit:
                    break
                self.early += 1
            out.append(self._pop())
        return out

    def _pop(self) -> tuple:
        entry = heapq.heappop(self._heap)[2]
        self.bytes -= len(entry[2])
        key = entry[1]
        left = self.per_key[key] - 1
        if left:
            self.per_key[key] = left
        else:
            del self.per_key[key]
        return entry

    def release_all(self) -> list:
        """Everything held, in put order; nothing is held or waited for afterwards."""
        for publisher, lost in list(self._lost.items()):  # a cache not settled yet: its samples too
            if lost.fetched is not None:
                self._settle(lost, publisher, float("inf"))
        self._lost.clear()
        self.keys.clear()
        self.per_key.clear()
        self._live_ns.clear()
        out, self._heap, self.bytes = [e for _, _, e in sorted(self._heap, key=lambda h: h[:2])], [], 0
        return out


class PublisherWatch:
    """Follows the advanced publishers' liveliness tokens on ``keys`` for the ``intake``
    (:class:`recorder.record.Intake`: its ``lose``, ``back``, ``overdue``, ``fetched`` and
    ``forget``); :meth:`poll` (the session loop's every tick) fetches and forgets the overdue."""

    def __init__(self, session, keys: Iterable[str], intake) -> None:
        self._session, self._intake = session, intake
        self._threads: list[threading.Thread] = []
        self._fetching: set[Publisher] = set()
        liveliness = session.liveliness()
        self._subscribers = [liveliness.declare_subscriber(f"{key}{TOKEN_INFIX}**", self._on_token) for key in keys]

    def _on_token(self, sample) -> None:
        import zenoh

        parsed = publisher_of_token(str(sample.key_expr))
        if parsed is None:
            return
        key, publisher = parsed
        if sample.kind == zenoh.SampleKind.DELETE:
            self._intake.lose(publisher, key)
        elif self._intake.is_lost(publisher):  # back: ask its cache for its newest sample, off zenoh's thread
            self._start(self._probe, publisher, key)
        elif self._intake.meet(publisher, key):  # new: what its cache holds already, fetched by the recorder
            self._fetching.add(publisher)
            self._start(self._fetch, publisher, key, 0)

    def _probe(self, publisher: Publisher, key: str) -> None:
        newest = fetch_history(self._session, key, publisher=publisher, parameters="_max=1")
        self._intake.back(publisher, max((s.source_info.source_sn for s in newest if s.source_info is not None), default=None))

    def _fetch(self, publisher: Publisher, key: str, first_sn: int) -> None:
        try:
            samples = fetch_history(self._session, key, publisher=publisher, parameters=f"_sn={first_sn}..")
        finally:
            self._fetching.discard(publisher)
        self._intake.fetched(publisher, samples)

    def _start(self, target, *args) -> None:
        thread = threading.Thread(target=target, args=args, name="teleop-rejoin", daemon=True)
        thread.start()
        self._threads = [t for t in self._threads if t.is_alive()] + [thread]

    def poll(self) -> None:
        """Fetch what publishers back too long have not brought; forget those that stay away;
        write what time has let out (a met publisher's cache settled by :data:`CATCH_UP_S`)."""
        self._intake.settle()
        fetch, forget = self._intake.overdue()
        for publisher in forget:
            self._intake.forget(publisher)
        for publisher, key, first_sn in fetch:
            if publisher not in self._fetching:
                self._fetching.add(publisher)
                self._start(self._fetch, publisher, key, first_sn)

    def undeclare(self, timeout_s: float = 15.0) -> None:
        """Stop watching; wait for the probes and fetches under way (each bounded by the history timeout)."""
        for subscriber in self._subscribers:
            subscriber.undeclare()
        for thread in self._threads:
            thread.join(timeout_s)
