"""Recording across real test hosts (issue 14): network namespaces joined by veth pairs
(tests/netns.py), every party a `teleop` process on its own host, zenoh over mutual TLS.

The lab: a router host linked to each other host (a star):

    rig (teleop stream --rate 1) ---- router (teleop router) ---- rec1 (teleop record)
                                              |
                                              +------------------ rec2 (teleop record)

Parties reach each other through the router, so they run ``--mode client --connect
tls/<router>:7447`` with certificates from ``teleop certs`` (``--certs``, ``--tls-name``).
Outages are links set down (``tc netem`` is not available): longer than zenoh's 10 s lease, so
sessions really close. Without root, ``ip`` or CAP_SYS_ADMIN these tests skip and say why.
"""

from __future__ import annotations

import json
import os
import shutil
import threading
import time
from collections import Counter
from pathlib import Path

import netns
import pytest
from helpers_mcap import camera_stream, canonical, encode, scene_payload, small_episode, write_recording

from teleop_aog.recorder.reader import info, read_messages

PORT = 7447
#: How long a party may take to start, finish or show something; generous for a busy machine.
TIMEOUT_S = 90
#: A link outage longer than zenoh's lease (10 s): the sessions across it close.
LEASE_S = 10
#: Every host's net.ipv4.tcp_retries2 (docs/hosts.md "Outages"; Linux's default 15 retries for ~15 min).
TCP_RETRIES = "5"
#: How long a restarted recorder stays down.
DOWN_S = 2
RECORDER_TOPICS = "teleop/_recorder/"  # the recorder's own records (gaps, hand-marked events)

#: Waits (in a host) until N recorders hold their liveliness token, i.e. have subscribed.
RECORDERS_UP = """
import sys, time
from pathlib import Path
from teleop_aog.recorder.session import ZenohOptions, open_session
from teleop_aog.recorder.delivery import RECORDER_ALIVE
endpoint, certs, wanted, timeout = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
session = open_session(ZenohOptions(connect=(endpoint,), mode="client", certs_dir=certs, tls_name="router"), listen_default=False)
deadline = time.monotonic() + timeout
while True:
    alive = {str(r.ok.key_expr) for r in session.liveliness().get(RECORDER_ALIVE + "/*", timeout=2) if r.ok is not None}
    if len(alive) >= wanted:
        break
    if time.monotonic() > deadline:
        sys.exit(f"{len(alive)} of {wanted} recorder(s) up after {timeout:g} s")
    time.sleep(0.1)
session.close()
"""


# -- the lab ----------------------------------------------------------------------------------


@pytest.fixture
def lab(tmp_path):
    """A fresh set of test hosts (tests/netns.py), always torn down; logs under tmp_path/logs."""
    reason = netns.unavailable()
    if reason is not None:
        pytest.skip(f"test hosts unavailable: {reason}")
    with netns.Lab(tmp_path / "logs") as made:
        yield made


@pytest.fixture(scope="module")
def certs(tmp_path_factory, teleop):
    """The lab's CA and certificates (``teleop certs``), made once for the module."""
    directory = tmp_path_factory.mktemp("certs")
    teleop("certs", "--dir", directory, "--names", "rig,router,recorder,recorder2,intruder", timeout=TIMEOUT_S, check=0)
    return directory


class Site:
    """The star of the module docstring, with a TLS router running: hosts, links, endpoints."""

    def __init__(self, lab: netns.Lab, certs: Path, leaves: tuple[str, ...] = ("rig", "rec1", "rec2")) -> None:
        self.lab, self.certs = lab, certs
        self.links = lab.star("router", *leaves)
        self.router_host = lab.hosts["router"]
        for host in lab.hosts.values():  # docs/hosts.md "Outages": TCP gives up on a dead link after ~13 s
            host.sysctl("net.ipv4.tcp_retries2", TCP_RETRIES)
        self.router = self.start_router()

    def host(self, name: str) -> netns.Host:
        return self.lab.hosts[name]

    def endpoint(self, leaf: str) -> str:
        """The router's TLS endpoint as seen from ``leaf``."""
        return f"tls/{self.links[leaf].address(self.router_host)}:{PORT}"

    def client_args(self, leaf: str, tls_name: str) -> list[str]:
        return ["--mode", "client", "--connect", self.endpoint(leaf), "--certs", str(self.certs), "--tls-name", tls_name]

    def start_router(self) -> netns.Process:
        router = self.router_host.teleop("router", "--listen", f"tls/0.0.0.0:{PORT}", "--certs", str(self.certs))
        netns.wait_for(lambda: "listening" in router.stderr() or router.poll() is not None, TIMEOUT_S, "the router")
        assert router.poll() is None, router.stderr()
        return router

    def recorder(self, leaf: str, out: Path, *extra: str) -> netns.Process:
        name = "recorder" if leaf == "rec1" else "recorder2"
        return self.host(leaf).teleop("record", "--out", str(out), *extra, *self.client_args(leaf, name))

    def rig(self, recording: Path, *extra: str) -> netns.Process:
        return self.host("rig").teleop("stream", str(recording), "--rate", "1", "--wait", str(TIMEOUT_S), *extra,
                                       *self.client_args("rig", "rig"))

    def wait_recorders_up(self, wanted: int) -> None:
        """Until ``wanted`` recorders have subscribed (their liveliness tokens, seen from the router host)."""
        probe = self.router_host.python("-c", RECORDERS_UP, f"tls/127.0.0.1:{PORT}", str(self.certs), str(wanted), str(TIMEOUT_S),
                                        name="probe")
        assert probe.wait(TIMEOUT_S + 30) == 0, probe.stderr()

    def logs(self) -> str:
        """Every process's stderr tail, for assertion messages."""
        return "\n".join(f"--- {p.name} (rc {p.poll()}):\n{p.stderr()[-1500:]}" for p in self.lab.processes)


def _episode(path: Path, seconds: float, rig: str = "rig0") -> list[tuple[str, bytes]]:
    """Write a recording of one episode (5 streams at 90 Hz, events, scene, tf); its messages
    as ``teleop stream`` sends them (:func:`_streamed`)."""
    write_recording(path, small_episode(seconds, rig=rig))
    return _streamed(path)


def _streamed(path: Path) -> list[tuple[str, bytes]]:
    """The messages of a one-episode file written offline as ``teleop stream`` sends them: its
    SceneInfo with the ``episode_start`` of a live rig (the episode_start event's timestamp,
    each key's first seq in the file); SceneInfo payloads :func:`helpers_mcap.canonical`."""
    messages = [(m.topic, m.data) for m in read_messages(path)]
    first: dict[str, int] = {}
    for topic, data in messages:
        first.setdefault(topic, json.loads(data)["seq"])
    (start,) = [json.loads(d)["timestamp"] for t, d in messages if t.endswith("/events") and json.loads(d)["kind"] == "episode_start"]
    out = []
    for topic, data in messages:
        if topic.endswith("/scene"):
            data = json.dumps({**json.loads(data), "episode_start": {"timestamp": start, "first_seq": first}}).encode()
        out.append(canonical(topic, data))
    return out


def _live_episode(path: Path, seconds: float, rig: str = "rig0") -> list[tuple[str, bytes]]:
    """:func:`_episode` as a live rig sends it: SceneInfo once a second, each announcing the
    episode's start and every stream's first seq in it (``episode_start``); its messages."""
    return _live_episodes(path, [seconds], rig=rig)


def _live_episodes(path: Path, lengths: list[float], rig: str = "rig0", pause_s: float = 0.5) -> list[tuple[str, bytes]]:
    """Episodes of ``lengths`` seconds one after the other (``pause_s`` between an episode's end
    and the next one's start), as a live rig sends them: each stream's seq goes on across
    episodes, SceneInfo once a second announces the episode in progress (``episode_start``);
    written to ``path``, its messages."""
    messages, seq, t0 = [], {}, 1_700_000_000_000_000_000
    for episode, seconds in enumerate(lengths):
        body = [m for m in small_episode(seconds, rig=rig, t0_ns=t0, episode=episode) if not m[0].endswith("/scene")]
        keys = sorted({k for k, _, _ in body} | {f"teleop/{rig}/scene"})
        first = {k: seq.get(k, 0) for k in keys}
        start = {"timestamp": {"sec": t0 // 10**9, "nsec": t0 % 10**9}, "first_seq": first}
        for i in range(int(seconds) + 1):
            scene = json.loads(scene_payload(0, t0 + i * 10**9, rig=rig, episode=episode))
            body.append((f"teleop/{rig}/scene", encode({**scene, "episode_start": start}), t0 + i * 10**9))
        body.sort(key=lambda m: m[2])
        for key, data, log_ns in body:
            obj = json.loads(data)
            obj["seq"] = seq.setdefault(key, 0)
            seq[key] += 1
            messages.append((key, encode(obj), log_ns))
        t0 = max(t for _, _, t in body) + int(pause_s * 1e9)
    write_recording(path, messages)
    return [canonical(m.topic, m.data) for m in read_messages(path)]


def _unaccounted(directory: Path, sent: list[tuple[str, bytes]]) -> list[str]:
    """What a recorder's files neither hold nor write down: per stream, every seq the rig sent
    from the episode's start (seq 0) must be in the files or in exactly one teleop.Gap, never
    both, and no gap may name a seq the rig did not send. Empty when all is accounted for."""
    messages = [m for path in sorted(directory.glob("*.mcap")) for m in read_messages(path)]
    have = _seqs([(m.topic, m.data) for m in messages if not m.topic.startswith(RECORDER_TOPICS)])
    in_gaps: dict[str, list[int]] = {}
    for m in messages:
        if m.topic == RECORDER_TOPICS + "gaps":
            gap = json.loads(m.data)
            assert gap["count"] == gap["last_seq"] - gap["first_seq"] + 1
            in_gaps.setdefault(gap["stream"], []).extend(range(gap["first_seq"], gap["last_seq"] + 1))
    problems = []
    for topic, seqs in _seqs(sent).items():
        got, gaps = have.get(topic, set()), in_gaps.get(topic, [])
        missing = seqs - got
        if set(gaps) != missing or len(gaps) != len(set(gaps)):
            problems.append(f"{directory.name} {topic}: {len(missing)} missing (from seq {min(missing, default=None)}), "
                            f"{len(gaps)} in gap records")
    return problems


def _stamp_ns(data: bytes) -> int:
    stamp = json.loads(data)["timestamp"]
    return stamp["sec"] * 10**9 + stamp["nsec"]


def _misfiled(directory: Path, sent: list[tuple[str, bytes]]) -> list[str]:
    """What a recorder's episode files hold of other episodes, or lack of their own: file k
    (``<scene>_<k>.mcap``) must hold exactly the rig's messages stamped from episode k's
    ``episode_start`` event until episode k+1's. Empty when each file is its episode's."""
    starts = sorted(_stamp_ns(d) for t, d in sent if t.endswith("/events") and json.loads(d)["kind"] == "episode_start")
    files = sorted(directory.glob("*.mcap"))
    if len(files) != len(starts):
        return [f"{directory.name}: {len(files)} files for {len(starts)} episodes: {[p.name for p in files]}"]
    problems = []
    for k, path in enumerate(files):
        end = starts[k + 1] if k + 1 < len(starts) else float("inf")
        wanted = Counter(m for m in sent if (k == 0 or _stamp_ns(m[1]) >= starts[k]) and _stamp_ns(m[1]) < end)
        got = Counter(canonical(m.topic, m.data) for m in read_messages(path) if not m.topic.startswith(RECORDER_TOPICS))
        if got != wanted:
            keys = sorted({t for t, _ in (got - wanted) + (wanted - got)})
            problems.append(f"{directory.name}/{path.name}: {sum((got - wanted).values())} messages not of its episode, "
                            f"{sum((wanted - got).values())} of its episode elsewhere, on {', '.join(keys)}")
    return problems


def _recorded(directory: Path) -> list[tuple[str, bytes]]:
    """The rig's messages in every file of a recorder's directory (not the recorder's own records)."""
    return [canonical(m.topic, m.data) for path in sorted(directory.glob("*.mcap")) for m in read_messages(path)
            if not m.topic.startswith(RECORDER_TOPICS)]


def _seqs(messages: list[tuple[str, bytes]]) -> dict[str, set[int]]:
    seqs: dict[str, set[int]] = {}
    for topic, data in messages:
        seqs.setdefault(topic, set()).add(json.loads(data)["seq"])
    return seqs


def _recording_started(*directories: Path) -> bool:
    """Whether each directory holds a file with flushed messages (past the MCAP header)."""
    return all(any(p.stat().st_size > 2000 for p in d.glob("*.mcap")) for d in directories)


def _outage(link: netns.Link, seconds: float) -> None:
    """The link down for ``seconds`` (the wait is the outage itself), then up again."""
    link.down()
    try:
        time.sleep(seconds)
    finally:
        link.up()


def _finish(site: Site, rig: netns.Process, *recorders: netns.Process) -> int:
    """Wait for the rig to end, then stop the recorders cleanly (SIGTERM: exit 0); the rig's exit code."""
    rc = rig.wait(TIMEOUT_S * 3)
    for recorder in recorders:
        assert recorder.stop(TIMEOUT_S) == 0, site.logs()
    return rc


# -- delivery ---------------------------------------------------------------------------------


def _two_recorders_through_an_outage(site: Site, tmp_path: Path, outage_s: float) -> tuple[netns.Process, list]:
    """rec1 and rec2 recording ``tmp_path/src.mcap`` streamed by the rig, the rig's link down
    ``outage_s`` once both write; the rig done (exit 0) and the recorders stopped."""
    recorders = [site.recorder(leaf, tmp_path / leaf) for leaf in ("rec1", "rec2")]
    site.wait_recorders_up(2)
    rig = site.rig(tmp_path / "src.mcap")
    netns.wait_for(lambda: _recording_started(tmp_path / "rec1", tmp_path / "rec2"), TIMEOUT_S, "both recorders writing")
    _outage(site.links["rig"], outage_s)
    assert _finish(site, rig, *recorders) == 0, site.logs()
    return rig, recorders


def test_an_outage_longer_than_the_lease_loses_nothing_and_two_recorders_write_the_same(lab, certs, tmp_path):
    """The rig's link down 15 s mid-episode (past the 10 s lease, within the 60 s cache): both
    recorders' files hold every message the rig sent, once, and no gap; the rig exits 0."""
    outage_s = LEASE_S + 5
    site = Site(lab, certs)
    sent = _episode(tmp_path / "src.mcap", seconds=outage_s + 9)
    rig, recorders = _two_recorders_through_an_outage(site, tmp_path, outage_s)
    assert "all received by 2 recorder(s)" in rig.stdout()
    for leaf, recorder in zip(("rec1", "rec2"), recorders):
        assert Counter(_recorded(tmp_path / leaf)) == Counter(sent), f"{leaf}: {site.logs()}"  # everything, nothing twice
        for path in (tmp_path / leaf).glob("*.mcap"):
            assert info(path).gaps == [] and info(path).drops == 0
        assert "gaps" not in recorder.stdout()


@pytest.mark.slow  # 24.5 s of data, the outage, the reconnection
def test_through_the_router_an_outage_over_an_episode_boundary_files_each_sample_with_its_episode(lab, certs, tmp_path):
    """The rig's link down 15 s from early in a 6 s episode into the next one: both recorders'
    files hold every message once, no gap, each episode's file exactly that episode's
    messages (what they fetch back comes key by key: recorder.rejoin puts it back in put
    order); the rig exits 0."""
    outage_s = LEASE_S + 5
    site = Site(lab, certs)
    sent = _live_episodes(tmp_path / "src.mcap", [6, outage_s + 3])
    _, recorders = _two_recorders_through_an_outage(site, tmp_path, outage_s)
    for leaf in ("rec1", "rec2"):
        assert Counter(_recorded(tmp_path / leaf)) == Counter(sent), f"{leaf}: {site.logs()}"
        assert _misfiled(tmp_path / leaf, sent) == [], site.logs()
    for recorder in recorders:
        assert "gaps" not in recorder.stdout() and "met again after an outage" in recorder.stdout(), site.logs()


def _rss_mb(pid: int) -> float | None:
    """A process's resident memory (VmRSS), MB; None once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None


class RssSampler:
    """Samples the resident memory of some processes every ``period_s`` in a thread, with the
    seconds since the start: ``samples[name]`` is a list of (t, MB)."""

    def __init__(self, processes: dict[str, netns.Process], period_s: float = 0.25) -> None:
        for name, process in processes.items():  # `ip netns exec` execs the command: the pid becomes teleop's own
            cmdline = Path(f"/proc/{process.pid}/cmdline")
            netns.wait_for(lambda: process.poll() is not None or b"teleop_aog" in cmdline.read_bytes(), TIMEOUT_S,
                           f"{name} to start")
            assert process.poll() is None, process.stderr()
        self.samples: dict[str, list[tuple[float, float]]] = {name: [] for name in processes}
        self._pids = {name: p.pid for name, p in processes.items()}
        self._stop = threading.Event()
        self._started = time.monotonic()
        self._thread = threading.Thread(target=self._run, args=(period_s,), daemon=True)
        self._thread.start()

    def _run(self, period_s: float) -> None:
        while not self._stop.wait(period_s):
            for name, pid in self._pids.items():
                mb = _rss_mb(pid)
                if mb is not None:
                    self.samples[name].append((time.monotonic() - self._started, mb))

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()

    def between(self, name: str, start: float, end: float = float("inf")) -> list[float]:
        return [mb for t, mb in self.samples[name] if start <= t <= end]


@pytest.mark.slow  # 30 s of data, the outage, the reconnection
def test_a_camera_stream_beside_the_poses_survives_a_15_s_outage_and_the_recorders_memory_stays_flat(lab, certs, tmp_path):
    """`teleop stream` of a recording with a camera (100 kB frames at 30 Hz, 3 MB/s) beside the
    poses, the rig's link down 15 s from mid-episode (past the lease, within the 60 s cache the
    default 256 MB holds): the recorder's file holds every message of every stream, each seq
    once, and no gap; the rig exits 0. The recorder's resident memory, sampled all along, grows
    less than 45 MB over what it was before the outage (the frames the outage held back, fetched
    again after it), during the catching up and at the end: it keeps neither the backlog nor
    what it wrote (90 MB of frames)."""
    outage_s = LEASE_S + 5
    seconds = outage_s + 15
    site = Site(lab, certs, leaves=("rig", "rec1"))
    source = tmp_path / "src.mcap"
    write_recording(source, sorted(small_episode(seconds) + camera_stream(seconds), key=lambda m: m[2]))
    sent = _streamed(source)
    camera_mb = sum(len(d) for t, d in sent if t.endswith("/camera/head")) / 1e6
    recorder = site.recorder("rec1", tmp_path / "rec1")
    site.wait_recorders_up(1)
    rig = site.rig(source)
    memory = RssSampler({"recorder": recorder, "rig": rig})
    try:
        netns.wait_for(lambda: _recording_started(tmp_path / "rec1"), TIMEOUT_S, "the recorder writing")
        time.sleep(4)  # about 5 s into the episode: the recorder's memory has settled
        down = time.monotonic() - memory._started
        _outage(site.links["rig"], outage_s)
        up = time.monotonic() - memory._started
        rc = rig.wait(TIMEOUT_S * 3)
        end = time.monotonic() - memory._started
        assert recorder.stop(TIMEOUT_S) == 0, site.logs()
    finally:
        memory.stop()
    assert rc == 0, site.logs()
    assert "teleop stream:" not in rig.stderr(), rig.stderr()  # every cache holds its 60 s: no line about the budget
    assert _unaccounted(tmp_path / "rec1", sent) == [], site.logs()
    assert Counter(_recorded(tmp_path / "rec1")) == Counter(sent), site.logs()  # every seq of every stream, once
    for path in (tmp_path / "rec1").glob("*.mcap"):
        assert info(path).gaps == [] and info(path).drops == 0

    before = memory.between("recorder", down - 3, down)  # the recording under way, before the outage
    during, after = memory.between("recorder", down, end), memory.between("recorder", end - 2, end)
    rig_mb = memory.between("rig", 0, end)
    print(f"\nload average {' '.join(f'{x:.1f}' for x in os.getloadavg())}; recorder RSS, MB: before the outage {min(before):.0f}-{max(before):.0f}, during it and the catching up "
          f"{min(during):.0f}-{max(during):.0f}, at the end {min(after):.0f}-{max(after):.0f} "
          f"({len(memory.samples['recorder'])} samples; {camera_mb:.0f} MB of camera frames written, the outage "
          f"{down:.0f}-{up:.0f} s, the rig done at {end:.0f} s); the rig's RSS {min(rig_mb):.0f}-{max(rig_mb):.0f} MB")
    assert before and during and after
    # flat: never the 45 MB of frames the outage held back on top of what it had before. It settles
    # at 134-145 MB by the end, whatever the length of the recording; "before" is 106-129 MB, as
    # the sample falls before or after its buffers have grown (6 runs)
    assert max(during) - max(before) < 45, memory.samples["recorder"]
    assert max(after) - max(before) < 45, memory.samples["recorder"]


# tail_s: the rig goes on this long after the outage, for the recorder to reconnect and write the gap down
@pytest.mark.parametrize("outage_s,cache_s,tail_s", [pytest.param(12, 3, 8, id="12s-outage-3s-cache"),
                                                     pytest.param(120, 30, 15, id="120s-outage-30s-cache", marks=pytest.mark.slow)])
def test_an_outage_longer_than_the_cache_reports_exactly_the_gap(lab, certs, tmp_path, outage_s, cache_s, tail_s, teleop):
    """rec1's link down longer than the rig's cache: what rec1 lacks is exactly what its
    teleop.Gap records say (per stream, seq ranges and counts), `teleop info` and the summary
    show them; rec2, never cut off, has everything."""
    assert outage_s > LEASE_S and outage_s > cache_s
    site = Site(lab, certs)
    sent = _episode(tmp_path / "src.mcap", seconds=outage_s + tail_s)
    recorders = [site.recorder(leaf, tmp_path / leaf) for leaf in ("rec1", "rec2")]
    site.wait_recorders_up(2)
    rig = site.rig(tmp_path / "src.mcap", "--cache", str(cache_s))
    netns.wait_for(lambda: _recording_started(tmp_path / "rec1", tmp_path / "rec2"), TIMEOUT_S, "both recorders writing")
    _outage(site.links["rec1"], outage_s)
    _finish(site, rig, *recorders)

    assert Counter(_recorded(tmp_path / "rec2")) == Counter(sent), site.logs()
    got = _recorded(tmp_path / "rec1")
    assert len(got) == len(set(got)) and set(got) <= set(sent)
    missing_seqs = {topic: seqs - _seqs(got).get(topic, set()) for topic, seqs in _seqs(sent).items()}
    missing_seqs = {topic: seqs for topic, seqs in missing_seqs.items() if seqs}
    (path,) = (tmp_path / "rec1").glob("*.mcap")
    gaps = info(path).gaps
    assert gaps, f"an outage of {outage_s} s past a {cache_s} s cache left no gap: {site.logs()}"
    in_gaps: dict[str, set[int]] = {}
    for gap in gaps:
        assert gap["count"] == gap["last_seq"] - gap["first_seq"] + 1
        in_gaps.setdefault(gap["stream"], set()).update(range(gap["first_seq"], gap["last_seq"] + 1))
    assert in_gaps == missing_seqs  # exactly the gap: no missing sample unreported, none reported twice
    assert sum(g["count"] for g in gaps) == sum(len(s) for s in missing_seqs.values())
    # the 90 Hz streams and the 1 Hz tf lost at least the outage less the cache (cache_s at each one's own rate,
    # from the recording), at most the outage and the reconnection after it
    rates = {topic: 1 if topic.endswith("/tf") else 90 for topic in missing_seqs if topic.endswith(("/pose", "/input", "/tf"))}
    assert len(rates) == 6, missing_seqs.keys()
    for topic, hz in rates.items():
        assert (outage_s - cache_s - 1) * hz <= len(missing_seqs[topic]) <= (outage_s + tail_s) * hz, (topic, len(missing_seqs[topic]))

    shown = teleop("info", path, timeout=TIMEOUT_S, check=0)
    for gap in gaps:
        assert f"gap: {gap['count']} samples of {gap['stream']} lost (seq {gap['first_seq']}-{gap['last_seq']}" in shown.stdout
    as_json = teleop("info", path, "--json", timeout=TIMEOUT_S)
    assert json.loads(as_json.stdout)["files"][0]["gaps"] == gaps
    summary = recorders[0].stdout()
    assert f"gaps: {sum(g['count'] for g in gaps)} samples in {len(gaps)} gap(s) could not be recovered" in summary
    assert "gaps" not in recorders[1].stdout()


def test_the_router_restarts_and_recording_goes_on(lab, certs, tmp_path):
    """The router killed mid-episode (SIGKILL) and started again: the parties reconnect, the
    recorders fetch what was sent meanwhile, and both files are complete."""
    site = Site(lab, certs)
    sent = _episode(tmp_path / "src.mcap", seconds=12)
    recorders = [site.recorder(leaf, tmp_path / leaf) for leaf in ("rec1", "rec2")]
    site.wait_recorders_up(2)
    rig = site.rig(tmp_path / "src.mcap")
    netns.wait_for(lambda: _recording_started(tmp_path / "rec1", tmp_path / "rec2"), TIMEOUT_S, "both recorders writing")
    site.router.kill()
    site.router = site.start_router()
    assert _finish(site, rig, *recorders) == 0, site.logs()
    for leaf in ("rec1", "rec2"):
        assert Counter(_recorded(tmp_path / leaf)) == Counter(sent), f"{leaf}: {site.logs()}"
        assert all(info(p).gaps == [] for p in (tmp_path / leaf).glob("*.mcap"))


@pytest.mark.slow  # three restarts (25 s of data)
def test_a_restarted_recorder_picks_up_again_through_history(lab, certs, tmp_path):
    """Each recorder stopped mid-episode (SIGTERM) and started again into a new directory, three
    times in all: every new file holds what was sent while its recorder was down (from the
    rig's cache, which holds the whole session), and each recorder's files together hold every
    message."""
    site = Site(lab, certs)
    sent = _episode(tmp_path / "src.mcap", seconds=22)
    dirs = {"rec1": [tmp_path / "rec1-a"], "rec2": [tmp_path / "rec2-a"]}
    running = {leaf: site.recorder(leaf, dirs[leaf][0]) for leaf in dirs}
    site.wait_recorders_up(2)
    rig = site.rig(tmp_path / "src.mcap")
    netns.wait_for(lambda: _recording_started(dirs["rec1"][0], dirs["rec2"][0]), TIMEOUT_S, "both recorders writing")
    restarted: list[Path] = []  # the new directories
    for leaf, letter in (("rec1", "b"), ("rec2", "b"), ("rec1", "c")):
        assert running[leaf].stop(TIMEOUT_S) == 0, site.logs()
        time.sleep(DOWN_S)  # the recorder is down: the rig goes on sending
        new = tmp_path / f"{leaf}-{letter}"
        running[leaf] = site.recorder(leaf, new)
        netns.wait_for(lambda: _recording_started(new), TIMEOUT_S, f"{leaf} writing again")
        restarted.append(new)
        dirs[leaf].append(new)
    rc = _finish(site, rig, *running.values())

    # the session is shorter than the rig's cache: through history, each new file holds every
    # stream from its first sample on (what was sent while its recorder was down included)
    sent_set, late = set(sent), []
    for new in restarted:
        for topic, seqs in _seqs(_recorded(new)).items():
            if seqs != set(range(max(seqs) + 1)):
                late.append(f"{new.name}: {topic} from seq {min(seqs)}, {max(seqs) + 1 - len(seqs)} missing")
    assert not late, "history missing in restarted recorders' files: " + "; ".join(late)
    for leaf, directories in dirs.items():
        assert set().union(*(set(_recorded(d)) for d in directories)) == sent_set
        assert all(info(p).gaps == [] for d in directories for p in d.glob("*.mcap"))
    assert rc == 1 and "recorder" in rig.stderr()  # the stopped recorders did not confirm the end: their files lack it


@pytest.mark.slow  # 24 s of data, a late start and a restart
def test_a_late_and_a_restarted_recorder_account_for_every_sample(lab, certs, tmp_path):
    """rec2 started 10 s into a live episode, rec1 stopped mid-episode and started again into a
    new directory: each of their files holds every sample the rig sent from the episode's
    start, or writes each one it lacks down in a teleop.Gap, exactly (never silent)."""
    site = Site(lab, certs)
    sent = _live_episode(tmp_path / "src.mcap", seconds=24)
    first, late, again = tmp_path / "rec1-a", tmp_path / "rec2", tmp_path / "rec1-b"
    recorders = {"rec1": site.recorder("rec1", first)}
    site.wait_recorders_up(1)
    rig = site.rig(tmp_path / "src.mcap")
    netns.wait_for(lambda: _recording_started(first), TIMEOUT_S, "rec1 writing")
    started = time.monotonic()
    time.sleep(10)
    recorders["rec2"] = site.recorder("rec2", late)
    netns.wait_for(lambda: _recording_started(late), TIMEOUT_S, "rec2 writing")
    time.sleep(max(0.0, 14 - (time.monotonic() - started)))
    assert recorders["rec1"].stop(TIMEOUT_S) == 0, site.logs()
    time.sleep(DOWN_S)
    recorders["rec1"] = site.recorder("rec1", again)
    netns.wait_for(lambda: _recording_started(again), TIMEOUT_S, "rec1 writing again")
    rc = _finish(site, rig, *recorders.values())
    assert rc == 1 and "recorder" in rig.stderr(), site.logs()  # the stopped rec1 did not confirm the end
    assert _unaccounted(late, sent) + _unaccounted(again, sent) == [], site.logs()
    last = {topic: max(seqs) for topic, seqs in _seqs(_recorded(first)).items()}  # stopped: its tail is not a gap
    assert _unaccounted(first, [(t, d) for t, d in sent if json.loads(d)["seq"] <= last.get(t, -1)]) == []


@pytest.mark.slow  # 30 s of data, the outage, the reconnection
def test_peer_to_peer_an_outage_longer_than_the_lease_loses_nothing(lab, tmp_path):
    """The rig straight to the recorder (plain tcp/ with --insecure, each host with the kernel's
    default TCP settings), the link down 15 s from 6 s in: the file holds every message the rig
    sent, once, and no gap; the rig exits 0."""
    outage_s = LEASE_S + 5
    rig_host, rec_host = lab.host("rig"), lab.host("rec")
    link = lab.link(rec_host, rig_host)
    endpoint = f"tcp/{link.address(rec_host)}:{PORT}"
    sent = _live_episode(tmp_path / "src.mcap", seconds=outage_s + 15)
    recorder = rec_host.teleop("record", "--out", str(tmp_path / "rec"), "--listen", endpoint, "--insecure")
    rig = rig_host.teleop("stream", str(tmp_path / "src.mcap"), "--rate", "1", "--wait", str(TIMEOUT_S), "--connect", endpoint,
                          "--insecure")
    netns.wait_for(lambda: _recording_started(tmp_path / "rec"), TIMEOUT_S, "the recorder writing")
    time.sleep(5)  # about 6 s into the episode (the first flush is ~1 s in)
    _outage(link, outage_s)
    rc = rig.wait(TIMEOUT_S * 3)
    assert recorder.stop(TIMEOUT_S) == 0, recorder.stderr()
    logs = f"rig (rc {rc}): {rig.stderr()[-1500:]}\nrecorder: {recorder.stderr()[-1500:]}"
    assert _unaccounted(tmp_path / "rec", sent) == [], logs  # never silent, whatever happened
    assert Counter(_recorded(tmp_path / "rec")) == Counter(sent), logs  # and nothing lost, nothing twice
    assert rc == 0, logs


@pytest.mark.slow  # 25 s of data, the outage, the reconnection
def test_peer_to_peer_an_outage_over_an_episode_boundary_files_each_sample_with_its_episode(lab, tmp_path):
    """Peer to peer, the link down 15 s from 6 s into a 10 s episode until 10 s into the next:
    what the recorder fetches back comes key by key, not in the order the rig put it, yet each
    episode's file holds exactly that episode's messages (those stamped from its
    ``episode_start`` until the next one's), nothing lost, nothing twice."""
    outage_s = LEASE_S + 5
    rig_host, rec_host = lab.host("rig"), lab.host("rec")
    link = lab.link(rec_host, rig_host)
    endpoint = f"tcp/{link.address(rec_host)}:{PORT}"
    sent = _live_episodes(tmp_path / "src.mcap", [10, 14])
    recorder = rec_host.teleop("record", "--out", str(tmp_path / "rec"), "--listen", endpoint, "--insecure")
    rig = rig_host.teleop("stream", str(tmp_path / "src.mcap"), "--rate", "1", "--wait", str(TIMEOUT_S), "--connect", endpoint,
                          "--insecure")
    netns.wait_for(lambda: _recording_started(tmp_path / "rec"), TIMEOUT_S, "the recorder writing")
    time.sleep(5)
    _outage(link, outage_s)
    rc = rig.wait(TIMEOUT_S * 3)
    assert recorder.stop(TIMEOUT_S) == 0, recorder.stderr()
    logs = f"rig (rc {rc}): {rig.stderr()[-1500:]}\nrecorder: {recorder.stderr()[-1500:]}"
    assert Counter(_recorded(tmp_path / "rec")) == Counter(sent), logs
    assert "met again after an outage" in recorder.stdout(), logs  # the rig's session was lost and caught up
    assert _misfiled(tmp_path / "rec", sent) == [], logs
    assert rc == 0, logs


def test_a_recorder_that_joins_8_s_late_gets_the_history(lab, certs, tmp_path):
    """Through the router over TLS, rec2 started 8 s into a live episode: both recorders hold
    every message the rig sent, once, and no gap (rec2's first 8 s from the rig's cache); the
    rig exits 0."""
    site = Site(lab, certs)
    sent = _live_episode(tmp_path / "src.mcap", seconds=16)
    recorders = [site.recorder("rec1", tmp_path / "rec1")]
    site.wait_recorders_up(1)
    rig = site.rig(tmp_path / "src.mcap")
    netns.wait_for(lambda: _recording_started(tmp_path / "rec1"), TIMEOUT_S, "rec1 writing")
    time.sleep(7)  # about 8 s into the episode
    recorders.append(site.recorder("rec2", tmp_path / "rec2"))
    assert _finish(site, rig, *recorders) == 0, site.logs()
    for leaf in ("rec1", "rec2"):
        assert _unaccounted(tmp_path / leaf, sent) == [], site.logs()
        assert Counter(_recorded(tmp_path / leaf)) == Counter(sent), f"{leaf}: {site.logs()}"


@pytest.mark.slow  # the lease to wait out, 16 s of data, the reconnection
def test_a_recorder_that_meets_a_rig_only_after_it_has_published_gets_its_history(lab, certs, tmp_path):
    """rec2 running, but its link down from before the rig starts until about 7 s into the
    episode: it meets the rig's publishers only then, and fetches what their caches hold (the
    samples zenoh-ext's late-publisher history would drop): both recorders hold every message
    the rig sent, once, and no gap; the rig exits 0."""
    site = Site(lab, certs)
    sent = _live_episodes(tmp_path / "src.mcap", [16])
    recorders = [site.recorder(leaf, tmp_path / leaf) for leaf in ("rec1", "rec2")]
    site.wait_recorders_up(2)
    site.links["rec2"].down()
    try:
        time.sleep(LEASE_S + 2)  # rec2's session to the router closed: it knows nothing of what comes
        rig = site.rig(tmp_path / "src.mcap")
        netns.wait_for(lambda: _recording_started(tmp_path / "rec1"), TIMEOUT_S, "rec1 writing")
        time.sleep(6)
    finally:
        site.links["rec2"].up()
    assert _finish(site, rig, *recorders) == 0, site.logs()
    for leaf in ("rec1", "rec2"):
        assert _unaccounted(tmp_path / leaf, sent) == [], site.logs()
        assert Counter(_recorded(tmp_path / leaf)) == Counter(sent), f"{leaf}: {site.logs()}"


def test_an_outage_over_the_end_of_the_data_loses_nothing(lab, certs, tmp_path):
    """The rig's link down from mid-episode until after the rig sent its last message (past the
    lease, within the cache): the rig waits for the recorders it was delivering to, they fetch
    the tail from its cache when the link is back, and the rig exits 0."""
    outage_s = LEASE_S + 4
    site = Site(lab, certs)
    sent = _episode(tmp_path / "src.mcap", seconds=outage_s - 4)  # its last message goes out while the link is down
    recorders = [site.recorder(leaf, tmp_path / leaf) for leaf in ("rec1", "rec2")]
    site.wait_recorders_up(2)
    rig = site.rig(tmp_path / "src.mcap")
    netns.wait_for(lambda: _recording_started(tmp_path / "rec1", tmp_path / "rec2"), TIMEOUT_S, "both recorders writing")
    _outage(site.links["rig"], outage_s)
    rc = _finish(site, rig, *recorders)
    for leaf in ("rec1", "rec2"):
        got = _recorded(tmp_path / leaf)
        assert Counter(got) == Counter(sent), f"{leaf} has {len(got)} of {len(sent)} messages; rig: {rig.stderr()[-500:]}"
    assert rc == 0, site.logs()


# -- security ---------------------------------------------------------------------------------


def test_a_host_without_the_labs_certificate_can_neither_publish_nor_subscribe(lab, certs, tmp_path):
    """From another test host, while the rig records: no client certificate, a certificate of
    another CA (trusting the lab's CA, or not) or plain TCP cannot open a session to the
    router, so nothing of theirs reaches the recording and they receive nothing. The same host
    with the lab's certificate does receive (the refusals are the certificates' doing)."""
    site = Site(lab, certs, leaves=("rig", "rec1", "intruder"))
    intruder = site.host("intruder")
    sent = _episode(tmp_path / "src.mcap", seconds=14)  # on while the intruders try
    _episode(tmp_path / "intruder.mcap", seconds=3, rig="intruder")
    other = tmp_path / "other-ca"
    made = intruder.teleop_run("certs", "--dir", str(other), "--names", "rig,recorder")
    assert made.returncode == 0, made.stderr
    foreign = tmp_path / "foreign"  # the lab's CA certificate (public), a certificate of its own
    foreign.mkdir()
    shutil.copy(certs / "ca.pem", foreign / "ca.pem")
    for name in ("rig.pem", "rig.key", "recorder.pem", "recorder.key"):
        shutil.copy(other / name, foreign / name)
    no_certificate = tmp_path / "no-certificate.json5"
    no_certificate.write_text(json.dumps({
        "mode": "client", "connect": {"endpoints": [site.endpoint("intruder")]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tls": {"root_ca_certificate": str(certs / "ca.pem")}}}}))
    endpoint, address = site.endpoint("intruder"), site.links["intruder"].address(site.router_host)
    attempts = {
        "no certificate": lambda name: ["--zenoh-config", str(no_certificate)],
        "another CA's certificate": lambda name: ["--mode", "client", "--connect", endpoint, "--certs", str(foreign),
                                                  "--tls-name", name],
        "another CA altogether": lambda name: ["--mode", "client", "--connect", endpoint, "--certs", str(other), "--tls-name", name],
        "plain tcp": lambda name: ["--mode", "client", "--connect", f"tcp/{address}:{PORT}", "--insecure"],
    }

    recorder = site.recorder("rec1", tmp_path / "rec1")
    site.wait_recorders_up(1)
    rig = site.rig(tmp_path / "src.mcap")
    netns.wait_for(lambda: _recording_started(tmp_path / "rec1"), TIMEOUT_S, "the recorder writing")
    control = intruder.teleop_run("record", "--out", str(tmp_path / "control"), "--duration", "3",
                                  *site.client_args("intruder", "intruder"), timeout=TIMEOUT_S)
    assert control.returncode == 0, control.stderr
    assert set(_recorded(tmp_path / "control")) <= set(sent) and _recorded(tmp_path / "control")
    for what, args in attempts.items():
        publish = intruder.teleop_run("stream", str(tmp_path / "intruder.mcap"), "--wait", "5", *args("rig"), timeout=TIMEOUT_S)
        assert publish.returncode != 0 and "cannot open zenoh session" in publish.stderr, (what, publish.stderr)
        out = tmp_path / f"intruder-{what.replace(' ', '-')}"
        listen = intruder.teleop_run("record", "--out", str(out), "--duration", "3", *args("recorder"), timeout=TIMEOUT_S)
        assert listen.returncode != 0 and "cannot open zenoh session" in listen.stderr, (what, listen.stderr)
        assert not out.is_dir() or _recorded(out) == []
        assert "Traceback" not in publish.stderr + listen.stderr
    assert _finish(site, rig, recorder) == 0, site.logs()
    assert Counter(_recorded(tmp_path / "rec1")) == Counter(sent)  # the rig's messages, and nobody else's


@pytest.mark.parametrize("verb", ["router", "record"])
def test_a_plain_listen_beyond_loopback_is_refused_in_one_line(lab, tmp_path, verb):
    """`--listen tcp/<the host's address>` without --insecure: exit 2 and one line saying to use
    tls/ (or --insecure); with --insecure it listens, with a warning."""
    links = lab.star("router", "rig")
    host, address = lab.hosts["router"], links["rig"].address(lab.hosts["router"])
    out = ["--out", str(tmp_path / "out"), "--quiet"] if verb == "record" else []  # --quiet: no "recording ..." line first
    refused = host.teleop_run(verb, "--listen", f"tcp/{address}:{PORT}", *out, timeout=TIMEOUT_S)
    assert refused.returncode == 2
    assert refused.stderr.splitlines() == [
        f"teleop {verb}: --listen tcp/{address}:{PORT}: beyond loopback zenoh must be encrypted and authenticated: "
        f"use tls/{address}:{PORT} with certificates from `teleop certs` (or --insecure to allow plain traffic)"]
    allowed = host.teleop(verb, "--listen", f"tcp/{address}:{PORT}", "--insecure", *out)
    netns.wait_for(lambda: "neither encrypted nor authenticated" in allowed.stderr() or allowed.poll() is not None, TIMEOUT_S,
                   "the insecure warning")
    assert allowed.poll() is None, allowed.stderr()
    assert allowed.stop(TIMEOUT_S) == 0
    assert "Traceback" not in allowed.stderr()
