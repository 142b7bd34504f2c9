"""A camera of the rig into zenoh: the engine behind ``teleop camera``.

Frames come from anything PyAV (FFmpeg) opens: a V4L2 device (``/dev/video0``, the default),
a video file, or a generated source such as FFmpeg's ``lavfi`` ``testsrc2``. Each goes out as
``foxglove.CompressedImage`` JSON (JPEG, ``frame_id`` ``<name>_optical``, ``seq`` from 0) on
``teleop/<rig>/camera/<name>/image`` (``recorder.messages.camera_key``) through
``recorder.delivery.Publishers``, so ``teleop record`` records it beside the rig's poses.

PyAV rather than OpenCV: it is already a dependency (the exports encode video with it), it
brings no GUI libraries, it opens V4L2 devices, files and generated sources alike, and it hands
over a camera's own MJPEG packets untouched. A V4L2 camera is asked for MJPEG first (its
packets are published as they come: no decoding, no encoding) and for its own raw format when
it has no MJPEG; any other frame is encoded by :func:`utils.jpeg.encode_jpeg` (Pillow), which
costs about what PyAV's ``mjpeg`` encoder does and keeps libjpeg's quality scale
(docs/dependencies.md "PyAV (cameras)"). A frame of another size than ``--size`` is scaled.

Stamps are on the rig's clock: the host's wall clock in ns since the epoch, the clock the rig's
poses are stamped on (``rig.clock`` maps the headset's frame times onto it). A V4L2 frame
carries its capture time: FFmpeg's ``ts=abs`` gives it on the wall clock (converting the
kernel's monotonic stamps); a stamp further than :data:`CLOCK_SANITY_S` from the arrival is
replaced by the arrival and counted. A file or generated source is played at its own timing
(``utils.pacing.Pacer``): a frame is stamped with the wall clock at the first frame plus its
presentation time since, and goes out then.

Nothing is lost silently: frames the source skipped (a stamp more than 1.5 frame periods after
the previous one) are counted as the camera's drops; the frames between the source and the
encoder wait in a queue of :data:`QUEUE_FRAMES` and the oldest is dropped, and counted, when
the encoder and the link fall behind, so a slow recorder never stalls the camera; frames above
``--fps`` (from a source whose own rate is above it) are skipped and counted apart (asked
for, not lost).
"""

from __future__ import annotations

import base64
import queue
import re
import threading
import time
from dataclasses import dataclass, field
from fractions import Fraction

from teleop_aog.recorder.delivery import CacheBudget, Delivery
from teleop_aog.recorder.session import ZenohOptions
from teleop_aog.rig.errors import RigError

DEFAULT_DEVICE = "/dev/video0"
DEFAULT_FPS = 30.0
DEFAULT_QUALITY = 80
#: Frames waiting between the source and the encoder (~0.13 s at 30 Hz).
QUEUE_FRAMES = 4
#: After a stop, how long to wait for the source's thread to hand over its last frame, s.
STOP_WAIT_S = 1.0
#: A device stamp further than this from the frame's arrival is not on the wall clock.
CLOCK_SANITY_S = 5.0
#: FFmpeg demuxers that are live sources (they pace themselves and stamp their frames).
LIVE_FORMATS = ("video4linux2", "v4l2", "x11grab", "kmsgrab", "fbdev")
NS = 1_000_000_000
_NAME = re.compile(r"[A-Za-z0-9_.-]+")
_JPEG_START = b"\xff\xd8"


@dataclass(frozen=True)
class CameraOptions:
    """What to open and how to publish it.

    ``source``: a device, file or generated source; ``input_format``: the FFmpeg demuxer
    (``v4l2``, ``lavfi``, ...; None: ``v4l2`` for ``/dev/...``, else guessed from the file);
    ``input_options``: the demuxer's options (``-o KEY=VALUE``); ``size``: (width, height) of
    the published pictures (None: the source's); ``fps``: the most published a second (asked
    of a V4L2 camera as its frame rate); ``quality``: JPEG quality 1-100 of encoded frames;
    ``match_timeout_s``: how long to wait for a subscriber (None: as long as it takes).
    """

    source: str = DEFAULT_DEVICE
    rig: str = "xr"
    name: str = "head"
    input_format: str | None = None
    input_options: tuple[tuple[str, str], ...] = ()
    size: tuple[int, int] | None = None
    fps: float = DEFAULT_FPS
    quality: int = DEFAULT_QUALITY
    match_timeout_s: float | None = None
    cache: CacheBudget = field(default_factory=CacheBudget)
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)

    @property
    def key(self) -> str:
        from teleop_aog.recorder.messages import camera_key

        return camera_key(self.rig, self.name)


@dataclass
class CameraResult:
    """What a run published and lost (module docstring), and the recorders' confirmation."""

    key: str
    source: str
    width: int = 0
    height: int = 0
    passthrough: bool = False
    quality: int = DEFAULT_QUALITY
    published: int = 0
    dropped_camera: int = 0
    dropped_encoder: int = 0
    bad: int = 0  # frames the source gave that were no picture (a camera's damaged MJPEG)
    skipped: int = 0  # above --fps
    restamped: int = 0  # device stamps not on the wall clock: stamped at arrival
    first_ns: int | None = None
    last_ns: int | None = None
    duration_s: float = 0.0
    interrupted: bool = False
    endless: bool = True  # a source without an end of its own (a device, a generator)
    error: str | None = None  # why the source stopped early
    delivery: Delivery = field(default_factory=Delivery)

    @property
    def dropped(self) -> int:
        return self.dropped_camera + self.dropped_encoder + self.bad

    def summary(self) -> str:
        """What ``teleop camera`` prints at the end."""
        how = "interrupted after" if self.interrupted else "published"
        span = (self.last_ns - self.first_ns) / NS if self.published > 1 else 0.0
        rate = f" = {(self.published - 1) / span:.1f} fps" if span > 0 else ""
        kind = "JPEG as the source gave it" if self.passthrough else f"JPEG at quality {self.quality}"
        confirmed = f"; all received by {len(self.delivery.confirmed)} recorder(s)" if self.delivery.confirmed else ""
        lines = [f"{self.key}: {how} {self.published} frames ({self.width}x{self.height} {kind}) "
                 f"spanning {span:.2f} s{rate}{confirmed}",
                 f"  dropped {self.dropped}: {self.dropped_camera} by the camera, {self.dropped_encoder} with the encoder "
                 f"behind, {self.bad} not a picture; skipped {self.skipped} above --fps"]
        if self.restamped:
            lines.append(f"  {self.restamped} device stamps were not on the wall clock: stamped at arrival")
        return "\n".join(lines)


def parse_size(text: str) -> tuple[int, int]:
    """``WxH`` (``640x480``) as (width, height); RigError naming ``--size`` otherwise."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if m is None or not all(0 < int(v) <= 16384 for v in m.groups()):
        raise RigError(f"--size {text}: expected WIDTHxHEIGHT in pixels, such as 640x480")
    return int(m.group(1)), int(m.group(2))


def parse_option(text: str) -> tuple[str, str]:
    """``KEY=VALUE`` of ``-o``; RigError otherwise."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise RigError(f"-o {text}: expected KEY=VALUE (an FFmpeg demuxer option, such as input_format=yuyv422)")
    return key.strip(), value


def validate_options(options: CameraOptions) -> None:
    """Refuse options that cannot work, naming the flag (pure, no I/O)."""
    if not _NAME.fullmatch(options.name):
        raise RigError(f"--name {options.name}: letters, digits, '_', '.' and '-' only (it is part of the zenoh key)")
    if not _NAME.fullmatch(options.rig):
        raise RigError(f"--rig {options.rig}: letters, digits, '_', '.' and '-' only (it is part of the zenoh key)")
    if not 0 < options.fps <= 1000:
        raise RigError(f"--fps {options.fps:g}: must be > 0 and at most 1000")
    if not 1 <= options.quality <= 100:
        raise RigError(f"--quality {options.quality}: must be 1-100")
    if options.match_timeout_s is not None and not options.match_timeout_s > 0:
        raise RigError(f"--wait {options.match_timeout_s:g}: must be > 0")


#: A published frame's size for its cache, bytes a pixel: JPEG at 1.5 bits a pixel (a busy
#: picture at quality 80-90), base64 in JSON (4/3).
FRAME_BYTES_PER_PIXEL = 1.5 / 8 * 4 / 3


def frame_bytes(width: int, height: int) -> int:
    """The payload a camera frame's cache is sized for (:data:`FRAME_BYTES_PER_PIXEL`, and the
    JSON around the picture)."""
    return int(width * height * FRAME_BYTES_PER_PIXEL) + 256


def open_publishers(session, options: CameraOptions, size: tuple[int, int]):
    """The camera's ``recorder.delivery.Publishers`` (one key, its cache sized for ``size``
    pictures at ``--fps``): the one place they are made."""
    from teleop_aog.recorder.delivery import Publishers, StreamSize

    stream = StreamSize(options.key, rate_hz=options.fps, payload_bytes=frame_bytes(*size))
    return Publishers(session, [stream], cache=options.cache, name="teleop camera")


# -- the source ----------------------------------------------------------------------------


def _input_format(options: CameraOptions) -> str | None:
    if options.input_format:
        return options.input_format
    return "v4l2" if options.source.startswith("/dev/") else None


def _is_v4l2(fmt: str | None) -> bool:
    return fmt in ("v4l2", "video4linux2")


def open_source(options: CameraOptions):
    """The PyAV container of ``options.source`` and its video stream; RigError (one line) for a
    source that does not open or has no video."""
    import av

    fmt = _input_format(options)
    asked = dict(options.input_options)
    attempts = [asked]
    if _is_v4l2(fmt):
        device = {"ts": "abs", "framerate": f"{options.fps:g}"}
        if options.size is not None:
            device["video_size"] = f"{options.size[0]}x{options.size[1]}"
        device.update(asked)
        attempts = [device]
        if "input_format" not in asked:  # MJPEG first, else the camera's own raw format
            attempts = [{**device, "input_format": "mjpeg"}, device]
    error = None
    for opts in attempts:
        try:
            container = av.open(options.source, format=fmt, options=opts)
        except ValueError as exc:  # av.error.InvalidDataError and an unknown --format
            error = exc
            if "container format" in str(exc):
                raise RigError(f"--format {fmt}: FFmpeg has no such input format") from None
            continue
        except (av.FFmpegError, OSError) as exc:
            error = exc
            continue
        if not container.streams.video:
            container.close()
            raise RigError(f"{options.source}: no video stream")
        return container, container.streams.video[0]
    reason = getattr(error, "strerror", None) or str(error)
    raise RigError(f"{options.source}: cannot open as a camera or video ({reason})")


@dataclass
class _Frame:
    stamp_ns: int
    jpeg: bytes | None = None  # a camera's own JPEG (passthrough)
    rgb: object = None  # (H, W, 3) uint8, to encode


class _Capture:
    """The source's thread: reads, stamps, paces, decodes and scales frames into the queue."""

    def __init__(self, options: CameraOptions, container, stream, result: CameraResult, stop: threading.Event) -> None:
        self.options, self.container, self.stream, self.result, self.stop = options, container, stream, result, stop
        self.frames: queue.Queue = queue.Queue(maxsize=QUEUE_FRAMES)
        codec = stream.codec_context
        self.width, self.height = options.size or (codec.width, codec.height)
        self.live = any(name in LIVE_FORMATS for name in container.format.name.split(","))
        self.passthrough = codec.name == "mjpeg" and (codec.width, codec.height) == (self.width, self.height)
        rate = stream.average_rate or stream.guessed_rate
        self.period_ns = int(NS / rate) if rate else None
        self.fps_period_ns = NS / options.fps
        # A source at --fps or below is not thinned: a camera whose clock runs a hair fast
        # would otherwise lose a frame every few minutes to rounding.
        self.thin = not rate or rate > options.fps * 1.01
        self._pacer = None
        self._wall0_ns = self._first_pts_ns = None
        self._last_source_ns = None
        self._slot0_ns = self._last_slot = None
        self.thread = threading.Thread(target=self._run, name="camera-source", daemon=True)

    def start(self) -> None:
        self.thread.start()

    def _run(self) -> None:
        try:
            self._read()
        except Exception as exc:  # a device unplugged, a damaged file: the run ends, saying why
            self.result.error = f"{type(exc).__name__}: {getattr(exc, 'strerror', None) or exc}"
        finally:
            self._offer(None)  # the end, for the publishing loop

    def _read(self) -> None:
        import av

        for packet in self.container.demux(self.stream):
            if self.stop.is_set():
                return
            if self.passthrough:
                if packet.size == 0:  # the demuxer's end-of-stream packet
                    continue
                stamp = self._stamp(packet.pts, packet.time_base)
                if stamp is None:
                    continue
                data = bytes(packet)
                if not data.startswith(_JPEG_START):
                    self.result.bad += 1
                    continue
                self._offer(_Frame(stamp, jpeg=data))
                continue
            try:
                frames = packet.decode()  # the end-of-stream packet flushes the decoder
            except av.FFmpegError:  # a damaged packet is a lost frame
                self.result.bad += 1
                continue
            for frame in frames:
                stamp = self._stamp(frame.pts, frame.time_base)
                if stamp is None:
                    continue
                rgb = frame.to_ndarray(format="rgb24", width=self.width, height=self.height)
                self._offer(_Frame(stamp, rgb=rgb))
                if self.stop.is_set():
                    return

    def _stamp(self, pts: int | None, time_base: Fraction | None) -> int | None:
        """The frame's stamp on the rig's clock (module docstring), after pacing; None for a
        frame skipped above --fps."""
        arrival = time.time_ns()
        if pts is None or time_base is None:
            pts_ns = arrival
        else:
            pts_ns = int(pts * time_base * NS)
        if self.live:
            stamp = pts_ns
            if abs(stamp - arrival) > CLOCK_SANITY_S * NS:
                stamp = arrival
                self.result.restamped += 1
        else:
            if self._pacer is None:
                from teleop_aog.utils.pacing import Pacer

                self._pacer, self._wall0_ns, self._first_pts_ns = Pacer(pts_ns, 1.0), arrival, pts_ns
            if self._pacer.wait_for(pts_ns, self.stop):
                return None
            stamp = self._wall0_ns + (pts_ns - self._first_pts_ns)
        self._count_camera_drops(stamp)
        return stamp if not self.thin or self._wanted(stamp) else None

    def _count_camera_drops(self, stamp: int) -> None:
        last, self._last_source_ns = self._last_source_ns, stamp
        if last is not None and self.period_ns and stamp - last > 1.5 * self.period_ns:
            self.result.dropped_camera += round((stamp - last) / self.period_ns) - 1

    def _wanted(self, stamp: int) -> bool:
        """At most --fps: frame time slots of 1/fps, a quarter period early counting as on time,
        one frame a slot (a source at --fps keeps every frame, one at twice it every other)."""
        if self._slot0_ns is None:
            self._slot0_ns = stamp
        slot = int((stamp - self._slot0_ns) / self.fps_period_ns + 0.25)
        if self._last_slot is not None and slot <= self._last_slot:
            self.result.skipped += 1
            return False
        self._last_slot = slot
        return True

    def _offer(self, item: _Frame | None) -> None:
        """Queue ``item``; when the queue is full, drop its oldest frame (counted)."""
        while True:
            try:
                self.frames.put_nowait(item)
                return
            except queue.Full:
                try:
                    dropped = self.frames.get_nowait()
                except queue.Empty:
                    continue
                if dropped is not None:
                    self.result.dropped_encoder += 1


# -- publishing ----------------------------------------------------------------------------


def image_payload(stamp_ns: int, frame_id: str, jpeg: bytes, seq: int) -> bytes:
    """One ``foxglove.CompressedImage`` JSON payload (docs/design.md "Messages")."""
    from teleop_aog.recorder.messages import CompressedImage, FoxgloveTime, encode

    return encode(CompressedImage(timestamp=FoxgloveTime.from_ns(stamp_ns), frame_id=frame_id,
                                  data=base64.b64encode(jpeg).decode("ascii"), format="jpeg", seq=seq))


def run(options: CameraOptions, *, stop: threading.Event | None = None, session=None,
        on_waiting=None, on_frame=None) -> CameraResult:
    """Open the source, wait for a subscriber, publish frames until the source ends or ``stop``;
    what was published and lost. ``session``: an open zenoh session to publish on (default: one
    opened per ``options.zenoh``); ``on_waiting()`` is called once before the wait for a
    subscriber, ``on_frame(result)`` after each published frame (progress)."""
    from teleop_aog.recorder.session import open_session
    from teleop_aog.utils.jpeg import encode_jpeg

    validate_options(options)
    stop = stop or threading.Event()
    container, stream = open_source(options)
    result = CameraResult(key=options.key, source=options.source, quality=options.quality,
                          endless=container.duration is None)
    own_session, capture = session is None, None
    try:
        if own_session:
            session = open_session(options.zenoh, listen_default=False)
        codec = stream.codec_context
        with open_publishers(session, options, options.size or (codec.width, codec.height)) as publishers:
            if on_waiting is not None:
                on_waiting()
            publishers.wait_matched(options.match_timeout_s, stop)
            capture = _Capture(options, container, stream, result, stop)
            result.width, result.height, result.passthrough = capture.width, capture.height, capture.passthrough
            frame_id, key, put = f"{options.name}_optical", options.key, publishers.put
            started = time.monotonic()
            stop_seen: list[float] = []

            def stopped_waiting() -> bool:
                stop_seen[:] = stop_seen or [time.monotonic()]
                return time.monotonic() - stop_seen[0] > STOP_WAIT_S

            capture.start()
            try:
                while True:
                    try:
                        item = capture.frames.get(timeout=0.2)
                    except queue.Empty:  # a source stuck in a read past a stop is left behind
                        if stop.is_set() and (not capture.thread.is_alive() or stopped_waiting()):
                            break
                        continue
                    if item is None:
                        break
                    jpeg = item.jpeg if item.jpeg is not None else encode_jpeg(item.rgb, options.quality)
                    put(key, image_payload(item.stamp_ns, frame_id, jpeg, result.published))
                    result.published += 1
                    result.first_ns = item.stamp_ns if result.first_ns is None else result.first_ns
                    result.last_ns = item.stamp_ns
                    if on_frame is not None:
                        on_frame(result)
            finally:
                result.duration_s = time.monotonic() - started
                result.interrupted = stop.is_set()
                capture.thread.join(timeout=2.0)
                result.delivery = publishers.finish(patient=not stop.is_set()) if result.published else publishers.delivery
        return result
    finally:
        if capture is None or not capture.thread.is_alive():
            container.close()  # not under a thread stuck in a device read: the process ends anyway
        if own_session and session is not None:
            session.close()
