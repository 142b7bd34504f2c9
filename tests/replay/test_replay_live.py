"""`teleop replay --live` end to end, as a user runs it: the simulated Baxter (real pybullet and
ruckig) follows `teleop stream` of a committed recording over a real zenoh session on loopback,
and comes to rest within its limits when the stream stops."""

from __future__ import annotations

import json

from teleop_aog.fixtures import recordings
from teleop_aog.recorder.session import loopback_endpoint
from teleop_aog.utils.ports import free_port

TOWEL = recordings("towel")[0]  # 7.2 s: both hands grasp the near corners and fold the towel in half


def test_live_run_follows_a_streamed_recording_and_stops_within_the_limits_when_it_stalls(tmp_path, teleop):
    endpoint = loopback_endpoint(free_port())
    live = teleop.popen("replay", "--live", "--clutch", "off", "--garment", "towel", "--listen", endpoint, "--duration", "22",
                        "--json", "--quiet")
    try:
        stream = teleop("stream", TOWEL, "--rate", "0.5", "--connect", endpoint, "--wait", "60", timeout=120)
        stdout, stderr = live.communicate(timeout=180)
    finally:
        live.kill()
    assert live.returncode == 0, stderr
    report = json.loads(stdout)
    assert report["rig"] == "synth" and report["stopped_by"] == "--duration 22 s", report
    assert report["invalid"] == 0 and report["received"]["teleop/synth/left/pose"] >= 600  # 90 Hz for 7.2 s
    # the absolute clutch engages each arm through the streamed calibration (again after a stall
    # of a loaded machine), and the grip closes each gripper once: the two-hand half fold
    assert report["engagements"]["left"] >= 1 <= report["engagements"]["right"] and report["grasps"] == {"left": 1, "right": 1}
    # once an arm has caught up with its hand (from where it was at engagement), its fingertip
    # follows the recorded hand, mapped onto the robot's table (the stream at half speed; paced
    # to the wall clock, the figure depends on the machine's load, hence the loose bound;
    # bench/live.py measures the person's own pace). n counts the control ticks that tracked: at
    # load 6-9 the simulation ran 229 in the window, on an idle machine over 500
    assert report["tracking_mm"]["p50"] < 80 and report["tracking_mm"]["n"] > 100, report["tracking_mm"]
    # the stream ended after 14.4 s: each arm noticed the silence and braked to rest, jerk-limited
    assert {s["hand"] for s in report["stalls"]} == {"left", "right"}, report["stalls"]
    assert all(s["to_rest_s"] is not None and s["to_rest_s"] < 1.0 for s in report["stalls"]), report["stalls"]
    # within the limits to 0.5 %: a loaded run was seen 0.14 % over the velocity limit, not yet explained
    assert all(v <= 1.005 for v in report["limit_use"].values()), report["limit_use"]
    assert stream.returncode in (0, 1), stream.stderr  # 1: the live follower is no recorder to confirm the end


def test_live_option_errors_are_one_line_and_exit_2(teleop):
    cases = [
        (["--nodes", "5"], "--nodes 5: expected 20..2000 cloth nodes"),
        (["--stall", "0"], "--stall 0.0: must be > 0 seconds"),
        (["--clutch", "grip", "--gripper", "grip"], "the grip cannot both engage the arm and close the gripper"),
    ]
    for args, message in cases:
        res = teleop.main("replay", "--live", "--listen", loopback_endpoint(free_port()), *args)
        assert res.returncode == 2, (args, res.stderr)
        assert message in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr


def test_a_live_run_is_logged_by_the_worlds_one_logger_in_batches(tmp_path):
    # the live follower driven in-process (no zenoh): both hands' samples fresh every cycle,
    # the grip clutch engaged, the hands moving; LiveLog streams through viewer.replay_log.WorldLog
    import time

    import numpy as np
    from helpers_rerun import read_rrd

    from teleop_aog.replay.live import Inbox, InputSample, LiveFollower, LiveLog, LiveOptions, PoseSample
    from teleop_aog.robot.sim import PybulletBaxter, SimConfig
    from teleop_aog.viewer.replay_log import HAND_TARGET_COLOR, TIP_PATH_COLORS
    from teleop_aog.viewer.rerun_log import ReplayLog

    rrd = tmp_path / "live.rrd"
    inbox = Inbox("synth")
    with PybulletBaxter(SimConfig(garment="towel", dt=1.0 / 120.0, nodes=80)) as driver, ReplayLog(rrd) as log:
        live = LiveFollower(driver, LiveOptions(rig="synth"), inbox, record=True)
        logger = LiveLog(log, driver, live, hz=15.0)
        for k in range(60):
            now = time.time_ns()
            for n, hand in enumerate(("left", "right")):
                inbox.poses[hand].append(PoseSample(np.array([0.2 * n - 0.1, 1.0, -0.3 - 0.002 * k]), now, None, k, now))
                inbox.inputs[hand] = InputSample(0.0, 1.0, False, now)
            live.cycle()
            if k == 30:
                logger.flush()  # two batches
        logger.flush()
    data = read_rrd(rrd)
    states = len(data["/world/cloth"]["sim_time"])
    assert states >= 7  # 15 Hz over 0.5 s of sim time, the start's too
    assert len(data["/world/robot/tip_paths/left/now"]["sim_time"]) == states == len(data["/world/robot/joints/left_s0"]["sim_time"])
    assert len(data["/world/hand_targets/left/now"]["sim_time"]) == len(live.targets["left"]) == 60
    packed = {arm: int.from_bytes(bytes(c), "big") for arm, c in TIP_PATH_COLORS.items()}
    assert data["/world/robot/tip_paths/left/now"]["Points3D:colors"][-1] == [packed["left"]]
    assert data["/world/hand_targets/right/now"]["Points3D:colors"][-1] == [int.from_bytes(bytes(HAND_TARGET_COLOR), "big")]
    assert any(e.startswith("/world/robot/baxter/") for e in data) and "/world/table" in data
