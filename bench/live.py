"""Live teleoperation benchmark: latency from a sample's publication to the joint command
built from it, the time the fingertip takes to reach a step target (within 1 cm), and the
simulation's real-time factor while the Baxter follows. Prints figures (never asserts);
note the machine's load with them.

    python bench/live.py
    python bench/live.py --seconds 60 --hz 90 --step 0.10 --garment t-shirt

A child process plays the rig: both hands at ``--hz`` through the project's advanced
publishers (as ``teleop stream`` / ``teleop xr`` publish), swaying 5 cm at 0.4 Hz and jumping
``--step`` m every ``--every`` s, grip held (the clutch engaged), each pose stamped with the
wall clock. This process runs ``teleop replay --live``'s loop (replay.live.run_live) on the
simulated Baxter holding a garment, paced to the wall clock, with the world (the cloth) stepped
in a process of its own as ``teleop replay --live`` does (robot.sim_process); ``--world-here``
steps it in this process instead, the way it was first built, to compare.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import time

import numpy as np

RIG = "bench"


def _load() -> str:
    try:
        return "load average %.2f %.2f %.2f" % os.getloadavg()
    except OSError:
        return "load average n/a"


def publish(endpoint: str, seconds: float, hz: float, step_m: float, every_s: float, steps) -> None:
    """The rig (child process): poses and inputs of both hands; the wall-clock instants of the
    steps go back through ``steps`` (a queue)."""
    import threading

    from teleop_aog.recorder.delivery import CacheBudget, Publishers
    from teleop_aog.recorder.messages import (
        Buttons,
        ControllerInput,
        FoxgloveTime,
        Pose,
        PoseInFrame,
        Quaternion,
        Thumbstick,
        Time,
        Vector3,
        encode,
        stream_key,
    )
    from teleop_aog.recorder.session import ZenohOptions, open_session

    session = open_session(ZenohOptions(connect=(endpoint,)), listen_default=False)
    keys = {(h, k): stream_key(RIG, k, h) for h in ("left", "right") for k in ("pose", "input")}
    base = {"left": np.array([-0.15, 1.0, -0.45]), "right": np.array([0.15, 1.0, -0.45])}
    done = []
    with Publishers(session, list(keys.values()), cache=CacheBudget(5.0)) as pubs:
        pubs.wait_matched(30.0, threading.Event())
        t0 = time.perf_counter()
        k, seq, side = 0, 0, 1.0
        next_step = every_s
        while True:
            t = k / hz
            if t >= seconds:
                break
            if t >= next_step:
                side, next_step = -side, next_step + every_s
                done.append(time.time_ns())
            delay = t0 + t - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            now = time.time_ns()
            for hand in ("left", "right"):
                p = base[hand] + np.array([0.05 * np.sin(2 * np.pi * 0.4 * t), 0.0, step_m * (side - 1) / 2])
                pose = PoseInFrame(timestamp=FoxgloveTime.from_ns(now), frame_id="vr_world", seq=seq,
                                   pose=Pose(position=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                                             orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)))
                pubs.put(keys[(hand, "pose")], encode(pose))
                inp = ControllerInput(timestamp=Time.from_ns(now), hand=hand, seq=seq, trigger=0.0, grip=1.0,
                                      buttons=Buttons(a=False, b=False, x=False, y=False, thumbstick=False, menu=False),
                                      thumbstick=Thumbstick(x=0.0, y=0.0))
                pubs.put(keys[(hand, "input")], encode(inp))
            seq += 1
            k += 1
    session.close()
    steps.put(done)


def step_responses(samples: list, steps_ns: list[int], reach_m: float = 0.01) -> list[float]:
    """For every step (publication instant, ns) and hand: ms from it to the first cycle whose
    fingertip is within ``reach_m`` of a target that has taken the step (moved > half of it
    from its value before)."""
    out = []
    times = np.array([s[0] for s in samples])
    for t_step in steps_ns:
        i0 = int(np.searchsorted(times, t_step))
        if i0 == 0 or i0 >= len(samples):
            continue
        for hand in ("left", "right"):
            before = samples[i0 - 1][2].get(hand)
            if before is None:
                continue
            for t, tips, targets in samples[i0:]:
                target = targets.get(hand)
                if target is None or np.linalg.norm(target - before) < 0.03:
                    continue
                if np.linalg.norm(tips[hand] - target) <= reach_m:
                    out.append((t - t_step) / 1e6)
                    break
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0, help="how long the rig publishes (default 30)")
    parser.add_argument("--hz", type=float, default=90.0, help="input rate, Hz (default 90)")
    parser.add_argument("--step", type=float, default=0.10, help="step size, m (default 0.10)")
    parser.add_argument("--every", type=float, default=2.0, help="seconds between steps (default 2)")
    parser.add_argument("--garment", default="towel")
    parser.add_argument("--nodes", type=int, default=None, help="cloth nodes to aim at (default: live's, replay.live.LIVE_NODES)")
    parser.add_argument("--world-here", action="store_true",
                        help="step the world in the controller's process (default: in its own, as teleop replay --live)")
    parser.add_argument("--control-hz", type=float, default=None, help="control rate = sim step rate (default: live's, 120)")
    args = parser.parse_args()

    import threading

    from teleop_aog.recorder.session import ZenohOptions, loopback_endpoint, open_session
    from teleop_aog.replay.live import LiveOptions, run_live
    from teleop_aog.robot.driver import CartesianPath
    from teleop_aog.robot.sim import PybulletBaxter, SimConfig
    from teleop_aog.robot.sim_process import ProcessBaxter
    from teleop_aog.utils.child_process import ChildProcess
    from teleop_aog.utils.ports import free_port

    endpoint = loopback_endpoint(free_port())
    load0 = _load()
    session = open_session(ZenohOptions(listen=(endpoint,)), listen_default=True)
    steps = multiprocessing.get_context("spawn").Queue()  # the rig child is spawned (utils.child_process)
    dt = 1.0 / args.control_hz if args.control_hz else LiveOptions.dt
    sim = SimConfig(garment=args.garment, dt=dt, nodes=args.nodes or LiveOptions.nodes)
    samples: list = []

    def on_cycle(live) -> None:
        targets = {h: rows[-1][1] for h, rows in live.targets.items() if rows and live.hands[h].engaged}
        samples.append((time.time_ns(), {h: live.driver.tip(h) for h in ("left", "right")}, targets))

    stop = threading.Event()
    world = PybulletBaxter if args.world_here else ProcessBaxter
    with world(sim) as driver:
        # the arms start 12 cm over the garment's halves, inside the workspace bounds, so the
        # hands' sway and steps map onto targets the clamp leaves alone
        ws = driver.workspace.world_from_garment
        start = {"left": ws.apply([-0.12, 0.0, 0.12]), "right": ws.apply([0.12, 0.0, 0.12])}
        driver.move({arm: CartesianPath(np.array([driver.tip(arm), start[arm]])) for arm in start})
        child = ChildProcess.spawn(publish, (endpoint, args.seconds, args.hz, args.step, args.every, steps), name="bench-rig")
        options = LiveOptions(rig=RIG, clutch="grip", gripper="trigger", duration_s=args.seconds + 3.0)
        report = run_live(options, driver, stop, session=session, on_cycle=on_cycle, record=True)
        nodes = len(driver.cloth_model().rest_xy)
    child.wait(10)
    child.stop()
    session.close()
    steps_ns = steps.get(timeout=10) if not steps.empty() else []
    reach = step_responses(samples, steps_ns)
    where = "in the controller's process" if args.world_here else "in its own process"
    print(f"live follow: {args.garment} ({nodes} nodes, the world stepped {where}), dt {driver.control_period * 1e3:.2f} ms, "
          f"input {args.hz:g} Hz for {args.seconds:g} s; {load0} before, {_load()} after")
    print(f"  samples received: {sum(v for k, v in report.received.items() if k.endswith('/pose'))} poses; "
          f"cycles {report.cycles}, late {report.overruns} ({100 * report.overruns / max(report.cycles, 1):.1f}%)")
    print(f"  real-time factor while following: {report.real_time_factor:.3f} "
          f"({report.sim_seconds:.1f} s simulated in {report.wall_seconds:.1f} s)")
    for name, figures in report.latency_ms.items():
        print(f"  {name.replace('_', ' ')}: p50 {figures['p50']:.2f} ms, p99 {figures['p99']:.2f} ms, "
              f"max {figures['max']:.2f} ms over {figures['n']} samples")
    if reach:
        print(f"  step of {args.step * 100:.0f} cm reached within 1 cm: p50 {np.percentile(reach, 50):.0f} ms, "
              f"p99 {np.percentile(reach, 99):.0f} ms over {len(reach)} steps")
    if report.tracking_mm:
        t = report.tracking_mm
        print(f"  fingertip to target while engaged (after catching up): p50 {t['p50']:.1f} mm, p99 {t['p99']:.1f} mm")
    print(f"  stream stalls: {len(report.stalls)}; engagements {report.engagements}; joint limits used {report.limit_use}")


if __name__ == "__main__":
    main()
