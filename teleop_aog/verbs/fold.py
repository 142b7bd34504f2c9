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
    parser.add_argument("--spacing", type=float, default=None,
                        help="cloth mesh node spacing, m (default: the one giving robot.sim.SimConfig.nodes, ~240 nodes)")
    parser.add_argument("--gui", action="store_true", help="open the pybullet GUI instead of running headless")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from teleop_aog.robot.fold import fold_garment
    from teleop_aog.robot.sim import PybulletBaxter, SimConfig

    overrides = {"garment": args.garment, "gui": args.gui}
    if args.world:
        overrides["world"] = args.world
    if args.spacing is not None:
        overrides["spacing"] = args.spacing
    driver = PybulletBaxter(dataclasses.replace(SimConfig(), **overrides))
    report = fold_garment(driver, args.folds, on_action=None if args.quiet else _progress)
    out = report.to_json()
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"{report.garment} ({report.nodes} nodes, {report.world} world): R {out['reduction']:.3f} overall")
    for a in report.actions:
        print(f"  {a.label:28s} R {a.reduction:6.3f}   fold error {_cm(a.fold_error)}   grasped {a.grasped}")
    print(f"  {report.sim_seconds:.1f} s simulated, real-time factor {out['real_time_factor']}")
    return 0


def _progress(result) -> None:
    print(f"  {result.label}: R {result.reduction:.3f}, fold error {_cm(result.fold_error)}, "
          f"{result.sim_seconds:.1f} s simulated in {result.wall_seconds:.1f} s", file=sys.stderr)


def _cm(value: float | None) -> str:
    return "n/a" if value is None else f"{value * 100:.1f} cm"
