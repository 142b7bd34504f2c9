"""Learn bi-level knowledge (T-AOG, C-AOG, per-action Gaussians and trajectories) into model.json.

    teleop synth --scene F --demos 30 --out /tmp/demos
    teleop learn /tmp/demos --out /tmp/model.json --figures /tmp/figs
    teleop learn /tmp/all_scenes --per-scene --out /tmp/models/model.json   # model_A.json ...
    teleop learn /tmp/demos --out /tmp/model.json --physical garment.json   # + KETF (docs/model.md)

Inputs are .mcap episodes or directories searched for them. Unreadable or empty inputs and
episodes with no actions are bad input (exit 2) and nothing is written.
"""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "learn model.json (AOG, probabilities, Gaussians, trajectories, theta, KETF) from episodes"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("inputs", nargs="+", metavar="FILE_OR_DIR", help=".mcap episodes or directories of them")
    parser.add_argument("--out", required=True, metavar="model.json", help="where to write the model")
    parser.add_argument("--figures", metavar="DIR", help="also write Fig. 3/5-like PNGs into DIR")
    parser.add_argument(
        "--per-scene", action="store_true", help="one model per scene: OUT's name gets _<scene> (model_A.json, ...)"
    )
    parser.add_argument(
        "--physical", metavar="GARMENT.json", help="physical garment description (docs/model.md) to compute KETF against"
    )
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
    from teleop_aog.learner.learn import LearnOptions, learn_from_episodes, load_episodes, split_by_scene
    from teleop_aog.learner.model import save_model
    from teleop_aog.learner.report import summary

    options = LearnOptions(physical=_physical(args.physical), physical_source=args.physical or "")
    episodes = load_episodes(args.inputs, progress=None if args.quiet else _progress())
    out = Path(args.out)
    if args.per_scene:
        jobs = [(eps, out.with_name(f"{out.stem}_{scene}{out.suffix or '.json'}")) for scene, eps in split_by_scene(episodes).items()]
    else:
        jobs = [(episodes, out)]
    models = [(learn_from_episodes(eps, options), path) for eps, path in jobs]  # all learned before any write
    for model, path in models:
        save_model(model, path)
        print(path if args.quiet else summary(model, str(path)) + "\n")
        if args.figures:
            from teleop_aog.learner.figures import write_figures

            for fig in write_figures(model, args.figures):
                if not args.quiet:
                    print(f"figure: {fig}")
    return 0
