"""A recorder on a small file system (a real tmpfs): below --min-free it ends cleanly and says
so, tells the publisher, exits 1; a full disk (ENOSPC) gives one clear line, never a traceback,
and what was flushed before is recovered."""

from __future__ import annotations

import shutil
import signal
import subprocess
import time
import warnings
from pathlib import Path

import pytest
from helpers_mcap import small_episode, write_recording

from teleop_aog.recorder.reader import find_recordings, info, read_messages
from teleop_aog.recorder.recover import recover
from teleop_aog.recorder.session import loopback_endpoint
from teleop_aog.utils.ports import free_port

TIMEOUT = 60


@pytest.fixture
def small_disk(tmp_path):
    """A 1 MiB tmpfs mounted for the test (root only; skipped elsewhere, saying why)."""
    mount = tmp_path / "disk"
    mount.mkdir()
    if shutil.which("mount") is None:
        pytest.skip("no mount command here")
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mount)], capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True)


def _source(tmp_path: Path) -> Path:
    src = tmp_path / "src.mcap"
    write_recording(src, small_episode(30.0))
    return src


def test_below_min_free_the_recorder_stops_cleanly_and_the_publisher_hears_it(tmp_path, small_disk, teleop):
    endpoint = loopback_endpoint(free_port())
    out = small_disk / "session"
    recorder = teleop.popen("record", "--out", str(out), "--listen", endpoint, "--min-free", "0.6", "--quiet")
    stream = teleop.popen("stream", str(_source(tmp_path)), "--rate", "20", "--loop", "--connect", endpoint, "--wait", "30")
    try:
        rec_out, rec_err = recorder.communicate(timeout=TIMEOUT)
        stream.send_signal(signal.SIGINT)  # a looping stream runs until stopped
        _, stream_err = stream.communicate(timeout=TIMEOUT)
    finally:
        recorder.kill()
        stream.kill()
    assert recorder.returncode == 1, rec_err
    (line,) = [x for x in rec_err.splitlines() if x.strip()]
    assert line.startswith(f"teleop record: {out}: only ") and "below --min-free 0.6 MB: recording stopped" in line
    assert "stopped: low disk space" in rec_out
    files = find_recordings(out)
    assert sum(info(path).messages for path in files) > 0  # finished files: info would raise otherwise
    assert stream.returncode == 1 and "stopped:" in stream_err and "below --min-free" in stream_err, stream_err


def test_a_full_disk_is_one_line_and_the_flushed_part_is_recovered(tmp_path, small_disk, teleop):
    endpoint = loopback_endpoint(free_port())
    out = small_disk / "session"
    recorder = teleop.popen("record", "--out", str(out), "--listen", endpoint, "--min-free", "0", "--quiet")
    stream = teleop.popen("stream", str(_source(tmp_path)), "--rate", "20", "--loop", "--connect", endpoint, "--wait", "30")
    try:
        _, rec_err = recorder.communicate(timeout=TIMEOUT)
        stream.send_signal(signal.SIGINT)
        _, stream_err = stream.communicate(timeout=TIMEOUT)
    finally:
        recorder.kill()
        stream.kill()
    if "still finishing" in stream_err:  # the stop watchdog ended a wedged stream: keep its stacks in the log
        warnings.warn(f"teleop stream did not finish by itself after its recorder died:\n{stream_err}", stacklevel=1)
    assert recorder.returncode == 1, rec_err
    assert "Traceback" not in rec_err and "unexpected error" not in rec_err
    assert "no space left" in rec_err.lower() and str(out) in rec_err, rec_err
    salvaged = 0
    for path in out.glob("*.mcap"):
        report = recover(path, tmp_path / f"{path.stem}.recovered.mcap")
        salvaged += sum(1 for _ in read_messages(report.output))
    assert salvaged > 0


def test_too_little_space_to_start_is_refused(tmp_path, small_disk, teleop):
    started = time.monotonic()
    done = teleop("record", "--out", small_disk / "s", "--min-free", "100", timeout=TIMEOUT)
    assert done.returncode == 1 and time.monotonic() - started < TIMEOUT
    assert done.stderr.strip() == f"teleop record: {small_disk / 's'}: only 1 MB free, below --min-free 100 MB"
