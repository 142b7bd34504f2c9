"""Learn bi-level knowledge (T-AOG, C-AOG, per-action Gaussians and trajectories) into model.json.

    teleop synth --scene F --demos 30 --out /tmp/demos
    teleop learn /tmp/demos --out /tmp/model.json --figures /tmp/figs
    teleop learn /tmp/all_scenes --per-scene --out /tmp/models/model.json   # model_A.json ...
    teleop learn /tmp/demos --out /tmp/model.json --physical garment.json   # + KETF (docs/model.md)
    teleop learn /tmp/demos --out /tmp/model.json --holdout 0.2 --seed 1    # held-out figures
    teleop learn /tmp/live --out /tmp/model.json --scene-info scene.json    # recordings without a SceneInfo

Inputs are .mcap episodes or directories searched for them (docs/learning.md says what a
recording must hold). Unreadable or empty inputs and episodes with no actions are bad input
(exit 2) and nothing is written. Besides the model it reports the slips merged, the demos
outside the dominant structure and, with --holdout, the held-out log-likelihood and coverage
of the T-AOG and of a memorising baseline.
"""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "learn model.json (AOG, probabilities, Gaussians, trajectories, theta, KETF) from episodes"


def _fraction(text: str) -> float:
    value = float(text)
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"expected a fraction between 0 and 1, got {text}")
    return value


def _share(text: str) -> float:
    value = float(text)
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"expected a share in [0, 1), got {text}")
    return value


def _non_negative(text: str) -> float:
    value = float(text)
    if not value >= 0.0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from teleop_aog.learner.defaults import MIN_SUPPORT, SLIP_DISTANCE_M, SLIP_GAP_NS

    parser.add_argument("inputs", nargs="+", metavar="FILE_OR_DIR", help=".mcap episodes or directories of them")
    parser.add_argument("--out", required=True, metavar="model.json", help="where to write the model")
    parser.add_argument("--figures", metavar="DIR", help="also write Fig. 3/5-like PNGs into DIR")
    parser.add_argument(
        "--per-scene", action="store_true", help="one model per scene: OUT's name gets _<scene> (model_A.json, ...)"
    )
    parser.add_argument(
        "--physical", metavar="GARMENT.json", help="physical garment description (docs/model.md) to compute KETF against"
    )
    parser.add_argument("--scene-info", metavar="FILE", help="a teleop.SceneInfo JSON for recordings made without one")
    parser.add_argument("--holdout", type=_fraction, metavar="FRACTION",
                        help="hold out this share of the demos, learn on the rest, report held-out figures against a memorising baseline")
    parser.add_argument("--seed", type=int, default=0, help="seed of the held-out draw (default 0)")
    parser.add_argument("--min-support", type=_share, default=MIN_SUPPORT, metavar="SHARE",
                        help="set aside deviating demos rarer than this share instead of keeping them as "
                             f"low-probability branches (default {MIN_SUPPORT:g}: keep all)")
    parser.add_argument("--slip-gap", type=_non_negative, default=SLIP_GAP_NS / 1e9, metavar="SECONDS",
                        help=f"a re-grasp this soon after a release can be a slip (default {SLIP_GAP_NS / 1e9:g})")
    parser.add_argument("--slip-distance", type=_non_negative, default=SLIP_DISTANCE_M, metavar="METRES",
                        help=f"... if this close to where the hand let go or first grasped (default {SLIP_DISTANCE_M:g})")
    parser.add_argument("--quiet", action="store_true", help="print only the written paths")


def _physical(path: str | None) -> dict | None:
    import json

    from teleop_aog.learner.errors import LearnerError

    if path is None:
        return None
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise LearnerError(f"{path}: no such file") from None
    except (OSError, ValueError) as exc:
        raise LearnerError(f"{path}: not a readable JSON garment description ({exc})") from None


def _progress():
    """A one-line reading progress on a terminal's stderr (nothing when redirected)."""
    import sys

    if not sys.stderr.isatty():
        return None

    def show(done: int, total: int) -> None:
        end = "\n" if done == total else ""
        print(f"\rreading episodes {done}/{total}", end=end, file=sys.stderr, flush=True)

    return show


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from teleop_aog.learner.aog import InductionConfig
    from teleop_aog.learner.episode import load_scene_info
    from teleop_aog.learner.learn import LearnOptions, learn_episodes, load_episodes, split_by_scene
    from teleop_aog.learner.model import save_model
    from teleop_aog.learner.report import learn_report_lines, summary
    from teleop_aog.learner.segment import SegmentConfig

    options = LearnOptions(
        segment=replace(SegmentConfig(), slip_gap_ns=round(args.slip_gap * 1e9), slip_distance_m=args.slip_distance),
        induction=replace(InductionConfig(), min_support=args.min_support),
        physical=_physical(args.physical),
        physical_source=args.physical or "",
        holdout=args.holdout or 0.0,
        seed=args.seed,
    )
    scene = load_scene_info(args.scene_info) if args.scene_info else None
    episodes = load_episodes(args.inputs, progress=None if args.quiet else _progress(), scene=scene)
    out = Path(args.out)
    if args.per_scene:
        jobs = [(eps, out.with_name(f"{out.stem}_{scene}{out.suffix or '.json'}")) for scene, eps in split_by_scene(episodes).items()]
    else:
        jobs = [(episodes, out)]
    learned = [(learn_episodes(eps, options), path) for eps, path in jobs]  # all learned before any write
    for result, path in learned:
        save_model(result.model, path)
        if args.quiet:
            print(path)
        else:
            print("\n".join([summary(result.model, str(path)), *learn_report_lines(result.report)]) + "\n")
        if args.figures:
            from teleop_aog.learner.figures import write_figures

            for fig in write_figures(result.model, args.figures):
                if not args.quiet:
                    print(f"figure: {fig}")
    return 0
