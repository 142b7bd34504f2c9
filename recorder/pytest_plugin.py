"""pytest fixtures for testing your own zenoh subscribers against recorded teleop streams.

Installed with teleop-aog (the ``pytest11`` entry point ``teleop_aog``), so any test suite in the
same environment gets:

- ``zenoh_endpoint``: a free loopback endpoint, e.g. ``"tcp/127.0.0.1:40213"``;
- ``zenoh_session``: a zenoh session listening on that endpoint (peer mode, loopback only, no
  scouting), closed after the test. Subscribe on it directly, or start a subprocess with
  ``--connect <zenoh_endpoint>``;
- ``fixture_stream(path, rate=1.0, loop=False, topics=None, timeout=10.0)``: streams a
  recording (a file or a directory of them) into ``zenoh_session`` from a background thread.
  It waits for a matching subscriber first (``timeout`` seconds at most), publishes every
  message at its original timing scaled by ``rate`` (0 = as fast as possible), and returns a
  :class:`StreamHandle`: ``.wait()`` blocks until the stream ended and returns the
  :class:`recorder.stream.StreamResult` (``.sent``: per-topic counts, ``.total``);
  ``.stop()`` ends a ``loop=True`` stream. Streams still running are stopped after the test.

Example (a test a user would write)::

    import json, time

    def test_my_node_sees_every_right_hand_pose(zenoh_session, fixture_stream):
        poses = []
        sub = zenoh_session.declare_subscriber(
            "teleop/*/right/pose", lambda s: poses.append(json.loads(s.payload.to_bytes())))
        handle = fixture_stream("fixtures/recordings/towel/F_000.mcap", rate=0, topics="right/pose")
        result = handle.wait()
        # delivery is asynchronous: wait for the condition, then compare
        deadline = time.monotonic() + 10
        while len(poses) < result.total and time.monotonic() < deadline:
            time.sleep(0.01)
        sub.undeclare()
        assert len(poses) == result.sent["teleop/synth/right/pose"]
"""

from __future__ import annotations

import threading

import pytest

from teleop_aog.recorder.reader import find_recordings
from teleop_aog.recorder.session import ZenohOptions, loopback_endpoint, open_session
from teleop_aog.recorder.stream import StreamOptions, StreamResult, stream
from teleop_aog.utils.ports import free_port


class StreamHandle:
    """A recording being streamed from a background thread (see the module docstring)."""

    def __init__(self, options: StreamOptions, session):
        self._stop = threading.Event()
        self._result: StreamResult | None = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(options, session), name="fixture-stream", daemon=True)
        self._thread.start()

    def _run(self, options: StreamOptions, session) -> None:
        try:
            self._result = stream(options, session=session, stop=self._stop)
        except BaseException as exc:  # handed to the test thread by wait()
            self._error = exc

    def wait(self, timeout: float = 60.0) -> StreamResult:
        """Block until the stream ended; re-raise its error; TimeoutError if still running."""
        self._thread.join(timeout)
        if self._thread.is_alive():
            raise TimeoutError(f"fixture stream still running after {timeout:g} s (loop=True? call stop())")
        if self._error is not None:
            raise self._error
        return self._result

    def stop(self) -> StreamResult | None:
        """End the stream now (a looping one too) and return what it sent."""
        self._stop.set()
        self._thread.join()
        return self._result

    @property
    def done(self) -> bool:
        return not self._thread.is_alive()

    @property
    def sent(self) -> dict[str, int]:
        """Per-topic counts once the stream ended (``{}`` before)."""
        return dict(self._result.sent) if self._result is not None else {}


@pytest.fixture
def zenoh_endpoint() -> str:
    """A free loopback endpoint for this test (``tcp/127.0.0.1:<port>``)."""
    return loopback_endpoint(free_port())


@pytest.fixture
def zenoh_session(zenoh_endpoint):
    """A loopback zenoh session listening on ``zenoh_endpoint``; closed after the test."""
    session = open_session(ZenohOptions(listen=(zenoh_endpoint,)), listen_default=True)
    try:
        yield session
    finally:
        session.close()


@pytest.fixture
def fixture_stream(zenoh_session):
    """Factory: ``fixture_stream(path, rate=1.0, loop=False, topics=None, timeout=10.0)``."""
    handles: list[StreamHandle] = []

    def start(path, rate: float = 1.0, loop: bool = False, topics: str | None = None,
              timeout: float = 10.0) -> StreamHandle:
        options = StreamOptions(paths=tuple(find_recordings(path)), rate=rate, loop=loop,
                                topics=topics, match_timeout_s=timeout)
        handle = StreamHandle(options, zenoh_session)
        handles.append(handle)
        return handle

    yield start
    for handle in handles:
        handle.stop()
