"""Robot benchmark: real-time factor of a whole scripted t-shirt fold, ruckig time per control
cycle, IK time per call. Prints figures (never asserts); note the machine's load with them.

    python bench/robot.py
    python bench/robot.py --garment towel --world legacy --spacing 0.03
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import numpy as np


def _load() -> str:
    try:
        return "load average %.2f %.2f %.2f" % os.getloadavg()
    except OSError:
        return "load average n/a"


def bench_ik(n: int = 200) -> dict:
    import pybullet as p

    from teleop_aog.robot import baxter
    from teleop_aog.robot.ik import ArmIk

    client = p.connect(p.DIRECT)
    try:
        solver = ArmIk(baxter.load(client), "left")
        rng = np.random.default_rng(0)
        targets = np.column_stack([rng.uniform(0.4, 0.75, n), rng.uniform(0.05, 0.35, n), rng.uniform(-0.14, -0.05, n)])
        t0 = time.perf_counter()
        cold = [solver.solve(t, yaw=0.0, seed=solver.neutral()) for t in targets[:20]]
        t_cold = (time.perf_counter() - t0) / 20
        # warm: a 1 cm-spaced path, each point seeded by the previous answer
        theta = np.linspace(0, np.pi, n)
        path = np.column_stack([0.55 - 0.19 * np.cos(theta), np.full(n, 0.24), -0.138 + 0.095 * np.sin(theta)])
        t0 = time.perf_counter()
        sol = solver.solve_path(path)
        t_warm = (time.perf_counter() - t0) / n
        err = max(np.linalg.norm(solver.forward(q) - x) for q, x in zip(sol.q[::10], path[::10]))
        return {"ik_cold_ms": 1e3 * t_cold, "ik_warm_ms": 1e3 * t_warm, "ik_calls": solver.calls,
                "ik_cold_max_err_mm": 1e3 * max(s.error for s in cold), "ik_path_max_err_mm": 1e3 * err}
    finally:
        p.disconnect(physicsClientId=client)


def bench_fold(garment: str, world: str | None, spacing: float | None) -> dict:
    """The scripted fold's figures: simulated and wall time of the folds alone (connect and its
    settling left out), stepping rate and real-time factor since the connect (settling in)."""
    from teleop_aog.robot.fold import fold_garment
    from teleop_aog.robot.sim import PybulletBaxter, SimConfig

    over = {"garment": garment}
    if world:
        over["world"] = world
    if spacing:
        over["spacing"] = spacing
    cfg = dataclasses.replace(SimConfig(), **over)
    driver = PybulletBaxter(cfg)
    report = fold_garment(driver)
    sim = report.sim_seconds - cfg.settle_s  # connect() lets the cloth settle for settle_s
    wall = report.wall_seconds - report.connect_seconds
    updates = sum(s.updates for s in driver.streamers.values())
    ruckig_s = sum(s.update_seconds for s in driver.streamers.values())
    return {
        "garment": garment, "world": cfg.world, "nodes": report.nodes, "connect_s": report.connect_seconds,
        "sim_s": sim, "wall_s": wall, "rtf": sim / wall, "rtf_stepping": report.real_time_factor,
        "steps_per_s": report.sim_seconds / cfg.dt / report.stepping_seconds,
        "ruckig_us_per_cycle": 1e6 * ruckig_s / max(updates, 1),
        "reduction": report.reduction,
        "actions": [(a.label, round(a.reduction, 3), a.fold_error and round(a.fold_error, 4)) for a in report.actions],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--garment", default="t-shirt")
    parser.add_argument("--world", choices=("legacy", "deformable"))
    parser.add_argument("--spacing", type=float)
    args = parser.parse_args()
    print(f"before: {_load()}  ({os.cpu_count()} cores)")
    ik = bench_ik()
    print(f"IK: {ik['ik_cold_ms']:.2f} ms per cold solve (neutral seed, max err {ik['ik_cold_max_err_mm']:.2f} mm), "
          f"{ik['ik_warm_ms']:.2f} ms per warm path point (max err {ik['ik_path_max_err_mm']:.2f} mm)")
    f = bench_fold(args.garment, args.world, args.spacing)
    print(f"fold {f['garment']} ({f['nodes']} nodes, {f['world']} world): {f['sim_s']:.1f} s simulated in "
          f"{f['wall_s']:.1f} s wall -> real-time factor {f['rtf']:.2f} (stepping only {f['rtf_stepping']:.2f}, "
          f"{f['steps_per_s']:.0f} steps/s); connect {f['connect_s']:.1f} s; R {f['reduction']:.3f}")
    print(f"  actions (label, R, fold error m): {f['actions']}")
    print(f"ruckig: {f['ruckig_us_per_cycle']:.1f} us per control cycle (7 DoF update)")
    print(f"after: {_load()}")


if __name__ == "__main__":
    main()
