"""Fold a garment on the simulated Baxter with the scripted fold, and report its metrics.

    teleop fold towel
    teleop fold t-shirt --folds left_sleeve right_sleeve left_hem+right_hem --json
    teleop fold towel --world deformable --spacing 0.03 --quiet

Each fold of the garment's definition (``robot.garments``) runs in order: grasp the keypoint(s),
carry them over a half-ellipse to their mirror image about the fold line, lay down, release.
Prints per-action size reduction R = 1 - A_after / A_before, fold error, and the overall R.
"""

from __future__ import annotations

import argparse
import json
import sys

HELP = "fold a garment on the simulated Baxter (scripted fold) and print R and fold error"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from teleop_aog.robot.garments import GARMENTS

    parser.add_argument("garment", help=f"one of {', '.join(sorted(GARMENTS))}")
    parser.add_argument("--folds", nargs="+", metavar="LABEL", help="run only these folds, in this order (default: all)")
    parser.add_argument("--world", choices=("legacy", "deformable"), default=None,
                        help="pybullet soft-body world (default: the one in robot.sim.SimConfig)")
    parser.add_argument("--spacing", type=float, default=None, help="cloth mesh node spacing, m (default 0.025)")
    parser.add_argument("--gui", action="store_true", help="open the pybullet GUI instead of running headless")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def run(args: argparse.Namespace) -> int:
    import dataclasses
    import time

    from teleop_aog.robot.errors import RobotError
    from teleop_aog.robot.fold import FoldConfig, execute, scripted_action
    from teleop_aog.robot.garments import GARMENTS
    from teleop_aog.robot.metrics import projected_area, size_reduction
    from teleop_aog.robot.sim import PybulletBaxter, SimConfig

    if args.garment not in GARMENTS:
        raise RobotError(f"unknown garment {args.garment!r}; expected one of {sorted(GARMENTS)}")
    garment = GARMENTS[args.garment]
    known = {f.label: f for f in garment.folds}
    labels = args.folds or [f.label for f in garment.folds]
    unknown = [l for l in labels if l not in known]
    if unknown:
        raise RobotError(f"{garment.name}: unknown fold labels {unknown}; expected some of {sorted(known)}")
    overrides = {"garment": garment.name, "gui": args.gui}
    if args.world:
        overrides["world"] = args.world
    if args.spacing is not None:
        overrides["spacing"] = args.spacing
    config = dataclasses.replace(SimConfig(), **overrides)
    fold_config = FoldConfig()
    t0 = time.perf_counter()
    with PybulletBaxter(config) as driver:
        start = driver.state(links=False)
        a0 = projected_area(start.cloth_vertices, start.cloth_triangles)
        actions = []
        for label in labels:
            result = execute(driver, scripted_action(driver, garment, known[label], fold_config), fold_config)
            actions.append(result)
            if not args.quiet:
                print(f"  {label}: R {result.reduction:.3f}, fold error {_cm(result.fold_error)}, "
                      f"{result.sim_seconds:.1f} s simulated in {result.wall_seconds:.1f} s", file=sys.stderr)
        end = driver.state(links=False)
        a1 = projected_area(end.cloth_vertices, end.cloth_triangles)
        sim_s, wall_s = driver.time_s, driver.wall_seconds
    out = {
        "garment": garment.name, "world": config.world, "nodes": len(start.cloth_vertices),
        "area_initial": round(a0, 6), "area_final": round(a1, 6), "reduction": round(size_reduction(a0, a1), 6),
        "actions": [a.to_json() for a in actions],
        "sim_seconds": round(sim_s, 3), "wall_seconds": round(time.perf_counter() - t0, 3),
        "real_time_factor": round(sim_s / wall_s, 3) if wall_s > 0 else None,
    }
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"{garment.name} ({out['nodes']} nodes, {config.world} world): R {out['reduction']:.3f} overall")
    for a in actions:
        print(f"  {a.label:28s} R {a.reduction:6.3f}   fold error {_cm(a.fold_error)}   grasped {a.grasped}")
    print(f"  {sim_s:.1f} s simulated, real-time factor {out['real_time_factor']}")
    return 0


def _cm(value: float | None) -> str:
    return "n/a" if value is None else f"{value * 100:.1f} cm"
