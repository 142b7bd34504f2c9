"""Delivery over zenoh (docs/design.md "Delivery guarantees"): publishers, recorders, and the proof
that a recorder has everything.

Publishers (:class:`Publishers`, what ``teleop stream``, ``teleop synth --publish`` and
``teleop xr`` send through): one ``zenoh.ext`` advanced publisher per key, BLOCK + RELIABLE at
DATA priority, with a sample cache, sequence numbers (:data:`MISS_DETECTION`: no heartbeat) and
publisher detection. Each cache is sized in seconds and bytes (:func:`plan_caches`): a stream
(:class:`StreamSize`: its rate and largest payload, :data:`RATE_BOUND_HZ` and a pose's size when
the caller cannot tell) keeps ``ceil(rate x --cache)`` samples, all of them within one memory
budget (:class:`CacheBudget`, ``--cache-mb``); when they do not fit, the largest streams keep a
shorter span and the publisher says so. A recorder's advanced subscriber (:func:`subscribe`)
fetches again what it missed (periodic queries, :data:`RECOVERY`: a heartbeat-driven recovery
stalled at full speed), so a link outage shorter than the cache span loses nothing; a recorder
that joins late fetches the caches' history itself (:func:`fetch_history`); what it cannot fetch
is a gap in the stream's ``seq``, which the recorder writes down (``teleop.Gap``).

Matching: an advanced publisher has no matching status in zenoh-python 1.10, so each key also
gets a plain publisher that never puts: its status says whether any subscriber, advanced or
plain (a user's own node), listens.

Recorders: each one holds a liveliness token ``teleop/_recorder/alive/<id>``, answers the
end-of-data query on ``teleop/_recorder/sync``, and says ``teleop/_recorder/done/<id>`` when it
stops on its own: at a limit of its own (it has what it wanted) or because it could not go on
(a full disk). :meth:`Publishers.finish` returns which of the recorders seen during the session
confirmed the end of the data.

The end-of-data query names, per key published, the ``seq`` of the last payload put
(:meth:`Publishers.last_seqs`; JSON ``{"last_seq": {key: seq}}``). A recorder answers
``{"id", "confirmed", "lacking"}`` at once, from what its writer has (never waiting for more
in zenoh's thread): confirmed when, of every named key it subscribes to, that seq is in its
files (written, or in a gap record: accounted for); else ``lacking`` (key -> the last seq it
wrote, or null), and the publisher asks again. Neither the order of the reply behind the
samples nor zenoh's delivery thread is relied on: a reply can overtake samples still to be
handed to the recorder (fragmented ones larger than a zenoh batch, or any behind a slow
write). A key whose last payload has no integer ``seq`` is left out (the recorder could only
count its samples, and a count is not comparable: a recorder's count holds other sessions'
samples and lacks what it joined too late for): for it a confirmation says only that the reply
came, which can overtake its last samples. A query without a payload (an older publisher, a user's tool) gets the recorder's id as its
whole answer, as before.
"""

from __future__ import annotations

import json
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from datetime import timedelta

from teleop_aog.recorder.errors import RecorderError
from teleop_aog.recorder.session import zenoh_reason

#: The samples a second a publisher's cache is sized for when its caller cannot tell: a
#: Quest's fastest frame rate.
RATE_BOUND_HZ = 120
#: The payload a cache is sized for when its caller cannot tell, bytes: a pose, a controller's
#: input, an event or a transform (180-230 bytes in the fixtures' recordings).
SMALL_PAYLOAD_BYTES = 256
#: A teleop.SceneInfo with a live rig's ``episode_start`` (1.3 kB in the fixtures' recordings).
SCENE_PAYLOAD_BYTES = 2048
#: What zenoh keeps besides the payload for each cached sample, bytes, with a margin (its key,
#: timestamp, source and encoding: 152-313 measured by bench/net.py, 390-620 by a bare zenoh
#: publisher; docs/hosts.md "Figures").
SAMPLE_OVERHEAD_BYTES = 640
#: Seconds of samples each publisher keeps for recorders that missed them. Also how long a
#: finishing publisher waits for a recorder it lost (:meth:`Publishers.finish`).
DEFAULT_CACHE_S = 60.0
#: The memory all of one publisher's caches may take, MB (10^6 bytes): 60 s of a rig's 8
#: streams at the bounds (64 MB) beside a 100 kB camera at 30 Hz (181 MB), a small part of what
#: the computer beside a headset has. Caches fill only as samples are put.
DEFAULT_CACHE_MB = 256.0
#: How often an advanced publisher tells subscribers its last sequence number, s.
HEARTBEAT_S = 0.5
#: How a subscriber learns it missed samples: the publishers' ``heartbeat`` (every HEARTBEAT_S),
#: their ``sporadic`` heartbeat (only when the last sequence number changed), or ``none`` (only
#: from the sequence numbers of the samples that do arrive).
MISS_DETECTIONS = ("heartbeat", "sporadic", "none")
#: How a recorder fetches what it missed: on the publishers' ``heartbeat`` (needs one), or by
#: ``periodic`` queries every PERIODIC_QUERY_S.
RECOVERIES = ("heartbeat", "periodic")
PERIODIC_QUERY_S = 1.0
#: The modes in use, chosen on bench/net.py --modes (docs/benchmarks.md): a heartbeat-driven
#: recovery stalled every full-speed run (a blocking put waited 5 s); periodic queries did not,
#: and lost nothing in the outage tests. bench/net.py measures the others by setting these.
MISS_DETECTION = "none"
RECOVERY = "periodic"
#: How long to wait for the recorders' end-of-data replies, s; also how long one attempt of
#: :meth:`Publishers.finish` asks again a recorder that has not written the last samples yet.
SYNC_TIMEOUT_S = 5.0
#: How often a recorder that answered "not yet" is asked again, s.
SYNC_RETRY_S = 0.05
#: Once one key matched, how long the others may take to match before streaming starts anyway.
MATCH_GRACE_S = 1.0

#: The recorders' control namespace: presence, end-of-data barriers, "done" words. Traffic
#: between recorders and publishers, not a rig's data: a recorder writes none of it it receives.
RECORDER_CONTROL_PREFIX = "teleop/_recorder/"
#: Every recorder answers queries here; a publisher's round trip to it is an end-of-data barrier.
RECORDER_SYNC_KEY = "teleop/_recorder/sync"
RECORDER_ALIVE = "teleop/_recorder/alive"
RECORDER_DONE = "teleop/_recorder/done"


def add_cache_argument(parser) -> None:
    """``--cache S`` and ``--cache-mb MB`` for a publishing verb (:meth:`CacheBudget.from_args`
    reads them)."""
    parser.add_argument("--cache", default=f"{DEFAULT_CACHE_S:g}", metavar="S",
                        help=f"seconds of each stream kept for recorders that lost the link, 60 or 60s "
                             f"(default {DEFAULT_CACHE_S:g})")
    parser.add_argument("--cache-mb", default=f"{DEFAULT_CACHE_MB:g}", metavar="MB",
                        help=f"the memory all streams' caches may take, MB; the largest streams keep less than "
                             f"--cache when they do not fit, and it says so (default {DEFAULT_CACHE_MB:g}: 60 s of a "
                             "rig's poses and of a 100 kB camera at 30 Hz)")


def _number(flag: str, text, unit: str = "") -> float:
    """``text`` (a number, or a string of one with an optional ``unit`` suffix) as a float."""
    if isinstance(text, (int, float)):
        return float(text)
    body = str(text).strip()
    if unit and body.lower().endswith(unit):
        body = body[: -len(unit)].strip()
    try:
        return float(body)
    except ValueError:
        example = "60 or 60s" if unit == "s" else "256"
        raise RecorderError(f"{flag} {text}: expected a number ({example})") from None


@dataclass(frozen=True)
class CacheBudget:
    """What a publisher's caches hold: ``seconds`` of each stream (``--cache``), all of them in
    ``mb`` MB (10^6 bytes, ``--cache-mb``). Bad values raise ``RecorderError`` naming the flag."""

    seconds: float = DEFAULT_CACHE_S
    mb: float = DEFAULT_CACHE_MB

    def __post_init__(self) -> None:
        if not 0 <= self.seconds < math.inf:  # NaN too
            raise RecorderError(f"--cache {self.seconds:g}: must be >= 0 seconds")
        if not 0 < self.mb < math.inf:
            raise RecorderError(f"--cache-mb {self.mb:g}: must be > 0 MB")

    @classmethod
    def from_args(cls, args) -> CacheBudget:
        """From ``--cache`` (``60`` or ``60s``) and ``--cache-mb`` (:func:`add_cache_argument`)."""
        return cls(_number("--cache", args.cache, "s"), _number("--cache-mb", args.cache_mb))

    @property
    def bytes(self) -> int:
        return int(self.mb * 1e6)


@dataclass(frozen=True)
class StreamSize:
    """One published key and what its cache is sized from: the most samples a second it sends
    (``rate_hz``) and its largest payload (``payload_bytes``). A caller that cannot tell leaves
    the bounds: :data:`RATE_BOUND_HZ`, :data:`SMALL_PAYLOAD_BYTES`."""

    key: str
    rate_hz: float = RATE_BOUND_HZ
    payload_bytes: int = SMALL_PAYLOAD_BYTES

    def __post_init__(self) -> None:
        if not 0 < self.rate_hz < math.inf or not 0 <= self.payload_bytes < math.inf:
            raise RecorderError(f"{self.key}: a stream's rate must be > 0 Hz and its payload >= 0 bytes "
                                f"(got {self.rate_hz:g} Hz, {self.payload_bytes} bytes)")

    @property
    def sample_bytes(self) -> int:
        """One cached sample's memory: the payload and zenoh's own (:data:`SAMPLE_OVERHEAD_BYTES`)."""
        return int(self.payload_bytes) + SAMPLE_OVERHEAD_BYTES


def bounded(key: str, rate_hz: float = RATE_BOUND_HZ) -> StreamSize:
    """The :class:`StreamSize` of one of a rig's JSON streams whose payloads its caller cannot
    tell: :data:`SMALL_PAYLOAD_BYTES`, :data:`SCENE_PAYLOAD_BYTES` for a ``scene`` key."""
    scene = key.rsplit("/", 1)[-1] == "scene"
    return StreamSize(key, rate_hz=rate_hz, payload_bytes=SCENE_PAYLOAD_BYTES if scene else SMALL_PAYLOAD_BYTES)


@dataclass(frozen=True)
class CachePlan:
    """One stream's cache: ``samples`` kept, of the ``wanted`` that span the asked seconds."""

    stream: StreamSize
    samples: int
    wanted: int

    @property
    def seconds(self) -> float:
        """The span the cache holds at the stream's rate."""
        return self.samples / self.stream.rate_hz

    @property
    def bytes(self) -> int:
        """Its estimated memory when full."""
        return self.samples * self.stream.sample_bytes

    @property
    def needed_bytes(self) -> int:
        """The memory the asked span would take."""
        return self.wanted * self.stream.sample_bytes

    @property
    def short(self) -> bool:
        return self.samples < self.wanted


def cache_samples(cache_s: float, rate_hz: float = RATE_BOUND_HZ) -> int:
    """Samples a cache keeps to hold ``cache_s`` seconds of a stream at ``rate_hz``: at least one."""
    if not 0 <= cache_s < math.inf:
        raise RecorderError(f"--cache {cache_s}: must be >= 0 seconds")
    return max(1, math.ceil(cache_s * rate_hz))


def plan_caches(streams: list[StreamSize], budget: CacheBudget) -> list[CachePlan]:
    """Each stream's cache (in the order given): ``ceil(rate x budget.seconds)`` samples, if all
    of them fit in ``budget.bytes``; else the memory is shared out max-min fair (water-filling):
    every stream that needs less than an equal share of what is left keeps its whole span, and
    the others, the largest, keep an equal share each, as many samples as fit in it (at least
    one). A pose stream (900 bytes a sample) is only cut when the budget cannot hold even the
    poses."""
    wanted = [cache_samples(budget.seconds, s.rate_hz) for s in streams]
    needs = [n * s.sample_bytes for n, s in zip(wanted, streams)]
    if sum(needs) <= budget.bytes:
        return [CachePlan(s, n, n) for s, n in zip(streams, wanted)]
    left, share = float(budget.bytes), {}
    order = sorted(range(len(streams)), key=needs.__getitem__)
    for rank, i in enumerate(order):
        level = left / (len(order) - rank)
        share[i] = min(needs[i], level)
        left -= share[i]
    return [CachePlan(s, min(n, max(1, int(share[i] // s.sample_bytes))), n)
            for i, (s, n) in enumerate(zip(streams, wanted))]


def _amount(n: float, unit: str) -> str:
    """``133 kB``, ``240 MB``, ``200 B``: three significant digits at most, SI prefixes."""
    for factor, prefix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if n >= factor:
            return f"{n / factor:.3g} {prefix}{unit}"
    return f"{n:.3g} {unit}"


def _span(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds >= 10 else f"{seconds:.2g} s"


def describe_short(plans: list[CachePlan], budget: CacheBudget) -> str | None:
    """The one line a publisher prints when caches hold less than ``--cache`` (None when none
    does), e.g. ``teleop/rig0/camera/head: 133 kB at 30 Hz needs 241 MB for 60 s; --cache-mb 256
    holds 48 s of it``; several such streams are listed in the one line."""
    short = [p for p in plans if p.short]
    if not short:
        return None

    def need(p: CachePlan) -> str:
        s = p.stream
        rate = f"{s.rate_hz:.0f}" if s.rate_hz >= 100 else f"{s.rate_hz:.3g}"
        return f"{_amount(s.payload_bytes, 'B')} at {rate} Hz needs {_amount(p.needed_bytes, 'B')}"

    if len(short) == 1:
        (p,) = short
        return f"{p.stream.key}: {need(p)} for {budget.seconds:g} s; --cache-mb {budget.mb:g} holds {_span(p.seconds)} of it"
    each = "; ".join(f"{p.stream.key}: {need(p)}, holds {_span(p.seconds)}" for p in short)
    return f"--cache-mb {budget.mb:g} holds less than {budget.seconds:g} s of {len(short)} streams: {each}"


@dataclass
class Delivery:
    """How a session's data reached the recorders: ``seen`` (ids of the recorders that were up
    at some point), ``confirmed`` (answered the end-of-data query that they hold the end),
    ``finished`` (stopped on their own at a limit of theirs, such as ``--episodes``: they have
    what they wanted, id -> why), ``failed`` (stopped on their own because they could not go
    on, such as a full disk, id -> why), ``stopped`` (stopped by their operator, id -> why) and ``lacking`` (answered,
    but had not written the last samples when last asked: id -> key -> (the last seq it wrote
    or None, the last seq put))."""

    seen: set[str] = field(default_factory=set)
    confirmed: set[str] = field(default_factory=set)
    finished: dict[str, str] = field(default_factory=dict)
    failed: dict[str, str] = field(default_factory=dict)
    stopped: dict[str, str] = field(default_factory=dict)
    lacking: dict[str, dict[str, tuple[int | None, int]]] = field(default_factory=dict)

    @property
    def unconfirmed(self) -> set[str]:
        """Recorders delivered to that neither confirmed the end, nor finished, failed or were stopped."""
        return self.seen - self.confirmed - set(self.finished) - set(self.failed) - set(self.stopped)

    def problem(self) -> str | None:
        """One line for a publisher to print and exit non-zero on, or None when all is well."""
        lines = [f"recorder {r} stopped: {why}" for r, why in sorted(self.failed.items())]
        lines += [f"recorder {r} was stopped ({why}) before the end of the data: its file lacks the tail"
                  for r, why in sorted(self.stopped.items()) if r not in self.confirmed]
        short = self.unconfirmed & set(self.lacking)
        lines += [f"recorder {r} had not written the end of the data when last asked ({self.describe_lacking(r)}): "
                  "its file may lack the tail" for r in sorted(short)]
        silent = self.unconfirmed - short
        if silent:
            lines.append(f"{len(silent)} recorder(s) did not confirm the end of the data "
                         f"({', '.join(sorted(silent))}): their files may lack the tail")
        return "; ".join(lines) or None

    def describe_lacking(self, recorder: str) -> str:
        """What ``recorder`` lacked, e.g. ``teleop/rig0/camera/head at seq 112 of 149`` (``short of
        seq 149``: it had written none of it, or its writer was busy for longer than it waits)."""
        return ", ".join(f"{key} at seq {have} of {last}" if have is not None else f"{key} short of seq {last}"
                         for key, (have, last) in sorted(self.lacking.get(recorder, {}).items()))


class Publishers:
    """One advanced publisher per stream (module docstring); a context manager.

    Parameters
    ----------
    session : zenoh.Session
        Opened with timestamping on (``recorder.bridge.open_session`` does it).
    streams : list of StreamSize or str
        Every stream that will be published (declared up front, so matching is known before
        the first sample), with its rate and largest payload; a plain key is :func:`bounded`.
    cache : CacheBudget
        The seconds of each stream kept for recorders that missed them, and the memory all the
        caches may take (:func:`plan_caches`).
    name : str
        What its lines on stderr start with (``teleop stream``).

    Streams whose caches hold less than ``cache.seconds`` are said on stderr in one line at
    ``__enter__`` (:func:`describe_short`); :attr:`plans` are the caches, :attr:`cache_s` the
    span they hold (``cache.seconds``, or the longest a shortened cache holds when all are).
    """

    def __init__(self, session, streams: list[StreamSize | str], *, cache: CacheBudget = CacheBudget(),
                 name: str = "teleop") -> None:
        self._session = session
        sizes = [bounded(s) if isinstance(s, str) else s for s in streams]
        self._keys = [s.key for s in sizes]
        self.budget = cache
        self.plans = {p.stream.key: p for p in plan_caches(sizes, cache)}
        self.cache_s = min(cache.seconds, max((p.seconds for p in self.plans.values()), default=0.0))
        self._name = name
        self._publishers: dict = {}
        self._probes: dict = {}
        self._declared: list = []
        self._matched: set[str] = set()
        self._changed = threading.Condition()
        self._last: dict[str, bytes] = {}  # key -> the last payload put
        self.delivery = Delivery()

    def __enter__(self) -> Publishers:
        try:
            self._declare()
        except BaseException:
            self.__exit__()
            raise
        return self

    def _declare(self) -> None:
        import zenoh
        from zenoh.ext import CacheConfig, declare_advanced_publisher

        short = describe_short(list(self.plans.values()), self.budget)
        if short:
            print(f"{self._name}: {short}", file=sys.stderr, flush=True)

        liveliness = self._session.liveliness()
        self._declared.append(liveliness.declare_subscriber(f"{RECORDER_ALIVE}/*", self._on_recorder, history=True))
        self._declared.append(self._session.declare_subscriber(f"{RECORDER_DONE}/*", self._on_done))
        for key in self._keys:
            qos = {"congestion_control": zenoh.CongestionControl.BLOCK, "reliability": zenoh.Reliability.RELIABLE,
                   "priority": zenoh.Priority.DATA}  # DATA: the queue the end-of-data query follows
            try:
                probe = self._session.declare_publisher(key, **qos)
                publisher = declare_advanced_publisher(
                    self._session, key, encoding=zenoh.Encoding.APPLICATION_JSON,
                    cache=CacheConfig(max_samples=self.plans[key].samples),
                    publisher_detection=True, **_miss_detection(), **qos)
            except zenoh.ZError as exc:
                raise RecorderError(f"{key}: not a zenoh key expression ({zenoh_reason(exc)}); "
                                    "leave it out with --topics") from None
            self._probes[key], self._publishers[key] = probe, publisher
            self._declared.append(probe.declare_matching_listener(self._on_matching(key)))
            if probe.matching_status.matching:
                self._set_matched(key, True)

    def __exit__(self, *exc) -> None:
        for entity in [*self._declared, *self._probes.values(), *self._publishers.values()]:
            entity.undeclare()
        self._declared, self._probes, self._publishers = [], {}, {}

    # -- matching --------------------------------------------------------------------------
    def _on_matching(self, key: str):
        def callback(status) -> None:
            self._set_matched(key, status.matching)
        return callback

    def _set_matched(self, key: str, matching: bool) -> None:
        with self._changed:
            (self._matched.add if matching else self._matched.discard)(key)
            self._changed.notify_all()

    def wait_matched(self, timeout_s: float | None, stop: threading.Event) -> tuple[str, ...]:
        """Block until a subscriber matches (then up to MATCH_GRACE_S for the other keys), or
        ``stop``. ``timeout_s`` None waits as long as it takes.

        Returns the keys still unmatched; raises ``RecorderError`` if none matched in time.
        """
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        with self._changed:
            while not self._matched and not stop.is_set():
                left = 0.2 if deadline is None else deadline - time.monotonic()
                if left <= 0:
                    raise RecorderError(
                        f"{self._keys[0]}: no subscriber matched within {timeout_s:g} s "
                        "(is `teleop record` running, and are --connect/--listen right?)"
                    )
                self._changed.wait(min(left, 0.2))
            grace_end = time.monotonic() + MATCH_GRACE_S
            while len(self._matched) < len(self._keys) and not stop.is_set():
                left = grace_end - time.monotonic()
                if left <= 0:
                    break
                self._changed.wait(left)
            return tuple(k for k in self._keys if k not in self._matched)

    @property
    def matched(self) -> frozenset[str]:
        """The keys some subscriber matches right now."""
        with self._changed:
            return frozenset(self._matched)

    # -- data and recorders ----------------------------------------------------------------
    def put(self, key: str, payload: bytes) -> None:
        self._publishers[key].put(payload)
        self._last[key] = payload

    def last_seqs(self) -> dict[str, int]:
        """Each key's last payload's ``seq`` (:func:`recorder.messages.seq_of`), for the keys
        put on whose last payload has one: what the end-of-data query names."""
        from teleop_aog.recorder.messages import seq_of  # numpy and scipy: not for every verb's --help

        seqs = {key: seq_of(payload) for key, payload in self._last.items()}
        return {key: seq for key, seq in seqs.items() if seq is not None}

    def _on_recorder(self, sample) -> None:
        import zenoh

        if sample.kind == zenoh.SampleKind.PUT:
            self.delivery.seen.add(str(sample.key_expr).rsplit("/", 1)[-1])

    def _on_done(self, sample) -> None:
        recorder = str(sample.key_expr).rsplit("/", 1)[-1]
        try:
            word = json.loads(sample.payload.to_bytes())
            why, complete, stopped = str(word["why"]), bool(word["complete"]), bool(word.get("stopped", False))
        except (ValueError, KeyError, TypeError):
            why, complete, stopped = "stopped (an unreadable word)", False, False
        (self.delivery.stopped if stopped else self.delivery.finished if complete else self.delivery.failed)[recorder] = why

    def finish(self, timeout_s: float = SYNC_TIMEOUT_S, attempts: int = 3, *, patient: bool = True,
               on_wait=None) -> Delivery:
        """Ask every recorder listening to confirm it has all that was published (module
        docstring), again for those that have not answered yet (a recorder that joined a moment
        ago may not be reachable by query yet), up to ``attempts`` times; the session's
        :class:`Delivery`.

        A recorder delivered to that is out of reach (its link is down: the rig's Wi-Fi dropped
        at the end of a demo) may come back and fetch the tail from this publisher's cache, which
        lives as long as the publisher. So, ``patient``, the publisher keeps asking, once a
        second, for as long as its caches span (:attr:`cache_s`: ``--cache``, or the longest span
        the budget let a cache keep): a recorder away for longer has lost samples anyway. A recorder that said it stopped is not waited for.
        ``on_wait(unconfirmed, seconds)`` is called once when that wait begins (default: a line
        on stderr).

        The query names each key's last ``seq`` (:meth:`last_seqs`); a recorder that answers it
        has not written them all yet is asked again every :data:`SYNC_RETRY_S`, for up to
        ``timeout_s`` an attempt, and then, ``patient``, as one out of reach (it may be fetching
        them from the cache); what it lacked when last asked is in ``Delivery.lacking``.
        """
        wanted = self.last_seqs()
        for _ in range(attempts):
            self._ask(wanted, timeout_s)
            if not self.delivery.unconfirmed:
                return self.delivery
        deadline = time.monotonic() + (self.cache_s if patient else 0.0)
        if self.delivery.unconfirmed and time.monotonic() < deadline:
            (on_wait or self._say_waiting)(sorted(self.delivery.unconfirmed), self.cache_s)
        while self.delivery.unconfirmed and (left := deadline - time.monotonic()) > 0:
            asked = time.monotonic()
            self._ask(wanted, min(timeout_s, left))
            time.sleep(max(0.0, min(1.0 - (time.monotonic() - asked), deadline - time.monotonic())))
        return self.delivery

    def _ask(self, wanted: dict[str, int], timeout_s: float) -> None:
        """The end-of-data query, again every SYNC_RETRY_S while a recorder not confirmed yet
        answers that it lacks some of ``wanted``, for up to ``timeout_s``."""
        delivery, deadline = self.delivery, time.monotonic() + timeout_s
        while True:
            answers = sync_with_recorders(self._session, max(0.0, deadline - time.monotonic()), wanted)
            for recorder, lacking in answers.items():
                if not lacking:
                    delivery.confirmed.add(recorder)
                    delivery.lacking.pop(recorder, None)
                elif recorder not in delivery.confirmed:
                    delivery.lacking[recorder] = {key: (have, wanted[key]) for key, have in lacking.items()
                                                  if key in wanted}
            waiting = delivery.unconfirmed & {r for r, lacking in answers.items() if lacking}
            if not waiting or deadline - time.monotonic() < 2 * SYNC_RETRY_S:
                return
            time.sleep(SYNC_RETRY_S)

    def _say_waiting(self, unconfirmed: list[str], seconds: float) -> None:
        short = [r for r in unconfirmed if r in self.delivery.lacking]
        silent = [r for r in unconfirmed if r not in self.delivery.lacking]
        parts = [f"{len(silent)} recorder(s) out of reach ({', '.join(silent)})"] if silent else []
        parts += [f"recorder {r} has not written the end yet ({self.delivery.describe_lacking(r)})" for r in short]
        print(f"{self._name}: {'; '.join(parts)}: waiting up to {seconds:.3g} s for them to fetch the tail from the "
              "cache (a second Ctrl-C quits now)", file=sys.stderr, flush=True)


def _miss_detection() -> dict:
    """The advanced publisher's ``sample_miss_detection`` argument for MISS_DETECTION."""
    from zenoh.ext import MissDetectionConfig

    if MISS_DETECTION == "none":  # sequence numbers (what recovery needs) without a heartbeat
        return {"sample_miss_detection": MissDetectionConfig(heartbeat=None, sporadic_heartbeat=None)}
    if MISS_DETECTION == "sporadic":
        return {"sample_miss_detection": MissDetectionConfig(heartbeat=None, sporadic_heartbeat=HEARTBEAT_S)}
    return {"sample_miss_detection": MissDetectionConfig(heartbeat=HEARTBEAT_S)}


def sync_with_recorders(session, timeout_s: float = SYNC_TIMEOUT_S,
                        last_seq: dict[str, int] | None = None) -> dict[str, dict[str, int | None]]:
    """The recorders' answers to one end-of-data query: recorder id -> what it lacks of
    ``last_seq`` (key -> the last seq it wrote on it, or None; empty: it confirms it has
    everything). Empty at once when no recorder listens.

    Closing a session right after the last put can drop what is still queued for the link. The
    query goes through the same reliable, blocking, DATA-priority queue as the puts, behind
    them. ``last_seq`` (each key's last seq put; module docstring) makes a confirmation mean
    the recorder wrote those; without it (or from an older recorder, whose answer is its id
    alone) it means only that the recorder answered a query sent after the samples.
    """
    import zenoh

    payload = json.dumps({"last_seq": last_seq}).encode() if last_seq else None
    replies = session.get(
        RECORDER_SYNC_KEY,
        target=zenoh.QueryTarget.ALL,
        consolidation=zenoh.ConsolidationMode.NONE,
        congestion_control=zenoh.CongestionControl.BLOCK,
        priority=zenoh.Priority.DATA,
        timeout=timeout_s,
        payload=payload,
    )
    answers: dict[str, dict[str, int | None]] = {}
    for reply in replies:
        if reply.ok is not None:
            answer = _read_answer(reply.ok.payload.to_bytes())
            if answer is not None:
                answers[answer[0]] = answer[1]
    return answers


def _read_answer(data: bytes) -> tuple[str, dict[str, int | None]] | None:
    """(id, lacking) of a recorder's answer: its id alone (an older recorder, or a query that
    named no seq: nothing lacking), or the JSON one; None when it is neither."""
    if not data.startswith(b"{"):
        return data.decode("utf-8", "replace") or "?", {}
    try:
        answer = json.loads(data)
        recorder, lacking = str(answer["id"]), answer["lacking"]
        return recorder, {str(key): have if type(have) is int else None for key, have in dict(lacking).items()}
    except (ValueError, KeyError, TypeError):
        return None


def _read_query(payload) -> dict[str, int] | None:
    """The ``last_seq`` an end-of-data query names (key -> seq), or None when it names none
    (no payload, or one this recorder cannot read: the answer of a query without one)."""
    if payload is None:
        return None
    try:
        last_seq = json.loads(payload.to_bytes())["last_seq"]
        return {str(key): seq for key, seq in dict(last_seq).items() if type(seq) is int}
    except (ValueError, KeyError, TypeError):
        return None


# -- the recorder's side -------------------------------------------------------------------


def subscribe(session, key: str, callback, on_miss):
    """The recorder's advanced subscriber on ``key``: recovery of missed samples (RECOVERY),
    history from publishers that appear after it (late-publisher detection: a publisher met
    again after an outage longer than zenoh's lease is one, and this is what fetches what it
    sent meanwhile), and ``on_miss(miss)`` for what could not be recovered (``miss.nb`` samples
    from ``miss.source``). Its history of the publishers already there when it starts drops
    part of it (docs/hosts.md): the recorder fetches that itself too (:func:`fetch_history`)."""
    import zenoh
    from zenoh.ext import HistoryConfig, RecoveryConfig, declare_advanced_subscriber

    try:
        recovery = (RecoveryConfig(heartbeat=True) if RECOVERY == "heartbeat"
                    else RecoveryConfig(periodic_queries=timedelta(seconds=PERIODIC_QUERY_S)))
        subscriber = declare_advanced_subscriber(session, key, callback, history=HistoryConfig(detect_late_publishers=True),
                                                 recovery=recovery, subscriber_detection=True)
    except zenoh.ZError as exc:
        raise RecorderError(f"--keys {key}: not a valid key expression ({zenoh_reason(exc)})") from None
    listener = subscriber.sample_miss_listener(on_miss)
    return subscriber, listener


#: How long a recorder waits for the publishers' caches to answer its history query, s.
HISTORY_TIMEOUT_S = 10.0


def fetch_history(session, key: str, timeout_s: float = HISTORY_TIMEOUT_S, *, publisher: tuple[str, int] | None = None,
                  parameters: str = "") -> list:
    """Every sample on ``key`` the advanced publishers' caches hold (zenoh samples, each with
    its publisher's ``source_info`` and timestamp): the query zenoh-ext's own history makes
    (``<key>/@adv/**``), answered by every cache, unconsolidated, replies on the data keys.
    ``publisher`` ``(zid, eid)``: that publisher's cache only; ``parameters``: the cache's
    selection, ``_sn=N..`` (from source sn N on) or ``_max=1`` (the newest sample).

    zenoh-ext's history (``HistoryConfig``) drops cached samples when a live one comes first
    while a per-publisher query of its recovery or of late-publisher detection is still under
    way (docs/hosts.md); the recorder holds live samples back while it runs this query instead
    (:meth:`recorder.record.Intake.hold`)."""
    import zenoh

    wanted = zenoh.KeyExpr(key)
    selector = f"{key}/@adv/**" if publisher is None else f"{key}/@adv/pub/{publisher[0]}/{publisher[1]}/**"
    replies = session.get(f"{selector}?{parameters}" if parameters else selector, target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE,
                          accept_replies=zenoh.ReplyKeyExpr.ANY, timeout=timeout_s)
    return [reply.ok for reply in replies if reply.ok is not None and wanted.intersects(reply.ok.key_expr)]


class RecorderPresence:
    """What makes a recorder known to publishers: its liveliness token, the end-of-data
    queryable, and the word it leaves when it stops on its own (:meth:`say_done`). ``id`` is
    its zenoh session id.

    ``keys`` are the key expressions the recorder subscribes to; ``lacking(wanted)`` says, of
    ``wanted`` (key -> seq, the keys among them it subscribes to), the keys whose seq its
    files do not hold yet, each with the last seq written (``recorder.record.Intake.lacking``:
    it must not wait for more samples, it is called in zenoh's thread)."""

    def __init__(self, session, keys, lacking) -> None:
        import zenoh

        self.id = str(session.info.zid())
        self._session = session
        self._keys = [zenoh.KeyExpr(k) for k in keys]
        self._lacking = lacking
        # The queryable first: declarations travel in order, so a publisher that sees the token
        # can already query it.
        self._queryable = session.declare_queryable(RECORDER_SYNC_KEY, self._answer)
        self._token = session.liveliness().declare_token(f"{RECORDER_ALIVE}/{self.id}")

    def _answer(self, query) -> None:
        try:
            wanted = _read_query(query.payload)
            if wanted is None:
                query.reply(RECORDER_SYNC_KEY, self.id.encode())
                return
            mine = {key: seq for key, seq in wanted.items() if self._subscribes(key)}
            lacking = self._lacking(mine) if mine else {}
            answer = {"id": self.id, "confirmed": not lacking, "lacking": lacking}
            query.reply(RECORDER_SYNC_KEY, json.dumps(answer).encode())
        except Exception:  # a raising zenoh callback is only printed; the publisher times out instead
            pass

    def _subscribes(self, key: str) -> bool:
        """Whether this recorder records ``key`` (not the recorders' control traffic)."""
        import zenoh

        if key.startswith(RECORDER_CONTROL_PREFIX):
            return False
        try:
            expr = zenoh.KeyExpr(key)
        except zenoh.ZError:
            return False
        return any(k.intersects(expr) for k in self._keys)

    def say_done(self, why: str, *, complete: bool, stopped: bool = False) -> None:
        """Tell publishers this recorder stopped: on its own, ``complete`` at a limit of its own
        (``why``: "3 episode(s) recorded"), not ``complete`` when it could not go on (a full
        disk); or ``stopped`` by its operator (a signal), so publishers do not wait for it."""
        word = {"why": why, "complete": complete, "stopped": stopped}
        self._session.put(f"{RECORDER_DONE}/{self.id}", json.dumps(word).encode())

    def undeclare(self) -> None:
        self._queryable.undeclare()
        self._token.undeclare()
