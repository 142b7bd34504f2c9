"""Show a model: the T-AOG as an indented tree with probabilities, and per-action knowledge.

    teleop show /tmp/model.json
"""

from __future__ import annotations

import argparse

HELP = "print a model.json: the AOG tree with probabilities and per-action knowledge"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("model", metavar="model.json", help="a model written by teleop learn")


def run(args: argparse.Namespace) -> int:
    from teleop_aog.learner.model import load_model
    from teleop_aog.learner.report import aog_text_lines, ketf_lines, knowledge_lines

    model = load_model(args.model)
    g = model.garment
    print(f"model {args.model}: scene {model.scene}, {len(model.demos)} demos, garment {g.type} {list(g.size)} m")
    print("T-AOG (Or-branch probabilities by MLE):")
    for line in aog_text_lines(model.aog):
        print("  " + line)
    print("Knowledge per action (garment frame, m):")
    for line in knowledge_lines(model):
        print("  " + line)
    for line in ketf_lines(model):
        print(line)
    return 0
