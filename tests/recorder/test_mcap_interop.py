"""Our files read with an independent MCAP implementation: the TypeScript @mcap/core reader.

``tests/ts/read.mjs`` prints per-topic counts, schema names, payload digests and metadata
names; they must match what we wrote. The test runs ``npm install`` in tests/ts when
node_modules is missing; without node/npm it is skipped, saying so.
"""

import hashlib
import json
import shutil
import subprocess
import warnings
from pathlib import Path

import pytest
from helpers_mcap import T0_NS, pose_payload, small_episode, write_recording

from teleop_aog.recorder.recover import recover
from teleop_aog.recorder.writer import WriterConfig

TS_DIR = Path(__file__).parents[1] / "ts"


def _skip(reason: str):
    warnings.warn(UserWarning(f"MCAP interop test skipped: {reason}"))
    pytest.skip(reason)


@pytest.fixture(scope="module")
def ts_reader():
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        _skip("node/npm not found on PATH: cannot run the TypeScript @mcap/core reader")
    if not (TS_DIR / "node_modules" / "@mcap" / "core").exists():
        res = subprocess.run([npm, "install", "--no-audit", "--no-fund"], cwd=TS_DIR,
                             capture_output=True, text=True, timeout=300)
        if res.returncode != 0:
            pytest.fail(f"npm install in {TS_DIR} failed:\n{res.stderr[-2000:]}")

    def read(path: Path) -> dict:
        res = subprocess.run([node, str(TS_DIR / "read.mjs"), str(path)], capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stderr
        return json.loads(res.stdout)

    return read


def _expected(msgs):
    counts, digests = {}, {}
    for key, payload, _ in msgs:
        counts[key] = counts.get(key, 0) + 1
        digests.setdefault(key, hashlib.sha256()).update(payload)
    return counts, {k: h.hexdigest() for k, h in digests.items()}


def test_typescript_reader_sees_our_episode(tmp_path, ts_reader):
    path = tmp_path / "ep.mcap"
    frames = [("teleop/rig0/camera/head/image",  # a camera's pictures (teleop camera), base64 in JSON
               json.dumps({"timestamp": {"sec": T0_NS // 10**9, "nsec": i * 10**8}, "frame_id": "head_optical",
                           "data": "/9j/4AAQSkZJRgABAQ==", "format": "jpeg", "seq": i}).encode(), T0_NS + i * 10**8 + 1)
              for i in range(10)]
    msgs = sorted(small_episode(seconds=2.0) + frames, key=lambda m: m[2])
    write_recording(path, msgs, config=WriterConfig(chunk_size=16 * 1024, flush_interval_s=0))
    got = ts_reader(path)
    counts, digests = _expected(msgs)
    assert got["summary"] is True
    assert got["counts"] == counts and got["sha256"] == digests
    assert got["schemas"]["teleop/rig0/head/pose"] == "foxglove.PoseInFrame"
    assert got["schemas"]["teleop/rig0/tf"] == "foxglove.FrameTransform"
    assert got["schemas"]["teleop/rig0/scene"] == "teleop.SceneInfo"
    assert got["schemas"]["teleop/rig0/camera/head/image"] == "foxglove.CompressedImage"
    assert set(got["schemaEncodings"].values()) == {"jsonschema"}
    assert set(got["messageEncodings"].values()) == {"json"}
    assert got["metadata"] == ["teleop.session"]


def test_typescript_reader_sees_invalid_unknown_and_recovered_files(tmp_path, ts_reader):
    path = tmp_path / "mixed.mcap"
    msgs = [("teleop/r/head/pose", pose_payload(0, T0_NS), T0_NS),
            ("teleop/r/head/pose", b"\xde\xad junk", T0_NS + 1),
            ("robot/status", b'{"ok": true}', T0_NS + 2)]
    write_recording(path, msgs)
    got = ts_reader(path)
    assert got["counts"] == {"teleop/r/head/pose": 1, "_invalid/teleop/r/head/pose": 1, "robot/status": 1}
    assert got["schemas"] == {"teleop/r/head/pose": "foxglove.PoseInFrame",
                              "_invalid/teleop/r/head/pose": None, "robot/status": None}

    cut = tmp_path / "cut.mcap"
    ep = small_episode(seconds=3.0)
    write_recording(tmp_path / "full.mcap", ep, config=WriterConfig(chunk_size=8 * 1024, flush_interval_s=0))
    cut.write_bytes((tmp_path / "full.mcap").read_bytes()[:40_000])
    report = recover(cut)
    got = ts_reader(report.output)
    assert got["summary"] is True and got["messages"] == report.messages
    assert got["counts"] == report.counts
    assert "teleop.session" in got["metadata"] and "teleop.recovery" in got["metadata"]
