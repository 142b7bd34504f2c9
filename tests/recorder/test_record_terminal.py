"""``teleop record`` in a terminal (a real pty): live status, space / r / q, terminal restored."""

import fcntl
import os
import pty
import select
import struct
import termios
import threading

from conftest import own_listen
from helpers_mcap import T0_NS, pose_payload, scene_payload, write_recording

from teleop_aog.recorder.reader import read_messages
from teleop_aog.recorder.record import RECORDER_EVENTS_KEY

TIMEOUT = 60


class Screen:
    """Everything the program wrote to the pty, read by a background thread."""

    def __init__(self, master_fd):
        self._fd = master_fd
        self._text = ""
        self._lock = threading.Condition()
        self._stop = False
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self):
        while not self._stop:
            if select.select([self._fd], [], [], 0.05)[0]:
                try:
                    data = os.read(self._fd, 65536)
                except OSError:
                    return
                with self._lock:
                    self._text += data.decode(errors="replace")
                    self._lock.notify_all()

    def wait_for(self, text, since=0, timeout=TIMEOUT):
        """Index just past the first ``text`` after position ``since``."""
        with self._lock:
            ok = self._lock.wait_for(lambda: self._text.find(text, since) >= 0, timeout)
            assert ok, f"{text!r} never appeared; screen ends with:\n{self._text[-2000:]}"
            return self._text.find(text, since) + len(text)

    def close(self):
        self._stop = True
        self._thread.join(5)

    @property
    def text(self):
        return self._text


def test_space_r_q_in_a_terminal(tmp_path, zenoh_endpoint, fixture_stream, teleop):
    head = "teleop/rig0/head/pose"
    msgs = [("teleop/rig0/scene", scene_payload(0, T0_NS, scene="B"), T0_NS)]
    msgs += [(head, pose_payload(i, T0_NS + i * 11_111_111), T0_NS + i * 11_111_111) for i in range(90)]
    src = tmp_path / "poses.mcap"
    write_recording(src, msgs)
    out = tmp_path / "out"

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 160, 0, 0))  # rows, columns
    before = termios.tcgetattr(slave)
    assert before[3] & termios.ICANON and before[3] & termios.ECHO
    rec = teleop.popen("record", "--out", out, "--connect", zenoh_endpoint, *own_listen(), stdin=slave, stdout=slave, stderr=slave, text=False,
                       start_new_session=True)
    screen = Screen(master)
    try:
        handle = fixture_stream(src, rate=1.0, loop=True, timeout=30)
        at = screen.wait_for(head)  # data is flowing and the status is live
        at = screen.wait_for("no episode yet", at)
        os.write(master, b" ")
        at = screen.wait_for("episode 0 RECORDING", at)
        os.write(master, b"r")
        at = screen.wait_for("episode 0: discarded, recording it again", at)
        os.write(master, b" ")
        at = screen.wait_for("episode 0 ended (1 done)", at)
        os.write(master, b"r")
        at = screen.wait_for("r: no episode in progress", at)
        os.write(master, b"q")
        assert rec.wait(TIMEOUT) == 0
        at = screen.wait_for("stopped: q pressed", at)
        handle.stop()
    finally:
        rec.kill()
        screen.close()
    after = termios.tcgetattr(slave)
    assert after[3] & termios.ICANON and after[3] & termios.ECHO  # cbreak undone
    os.close(slave)
    os.close(master)

    assert "(discarded and re-recorded: B_000.mcap)" in screen.text
    (path,) = out.glob("*.mcap")
    assert path.name == "B_000.mcap"
    messages = list(read_messages(path))
    own = [m.json() for m in messages if m.topic == RECORDER_EVENTS_KEY]
    assert [(e["kind"], e["episode"]) for e in own] == [("episode_start", 0), ("episode_end", 0)]
    start, end = (m.log_time_ns for m in messages if m.topic == RECORDER_EVENTS_KEY)
    poses_inside = [m for m in messages if m.topic == head and start <= m.log_time_ns <= end]
    assert poses_inside  # the re-recorded episode holds the rig's data, bytes untouched
    assert all(m.data in {p for _, p, _ in msgs} for m in poses_inside)
