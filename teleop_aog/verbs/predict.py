"""Next-action probabilities after a partial sequence, and P(task complete), from model.json.

    teleop predict /tmp/model.json                          # what comes first
    teleop predict /tmp/model.json left_sleeve right_sleeve
    teleop predict /tmp/model.json left_sleeve --json       # {"next": {label: p}, "end": p}

The distribution is exact under the learned grammar (Earley candidates, prefix probabilities):
the "next" probabilities and "end" sum to 1. An action the model never saw is exit 2.
"""

from __future__ import annotations

import argparse

HELP = "next-action distribution and P(task complete) after a prefix of actions"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("model", metavar="model.json", help="a model written by teleop learn")
    parser.add_argument("actions", nargs="*", metavar="ACTION", help="the actions done so far, in order")
    parser.add_argument("--json", action="store_true", help='print {"next": {label: p}, "end": p}')


def run(args: argparse.Namespace) -> int:
    import json

    from teleop_aog.learner.errors import LearnerError
    from teleop_aog.learner.model import load_model
    from teleop_aog.learner.pcfg import predict_next, to_pcfg

    model = load_model(args.model)
    try:
        prediction = predict_next(model.aog, args.actions, to_pcfg(model.aog))
    except LearnerError as exc:
        raise LearnerError(f"{args.model}: {exc}") from None
    if args.json:
        print(json.dumps({"next": prediction.next, "end": prediction.end}))
        return 0
    done = " ".join(args.actions) or "(nothing yet)"
    print(f"after {done} (prefix probability {prediction.prefix_probability:.4f}):")
    for label, p in sorted(prediction.next.items(), key=lambda kv: -kv[1]):
        print(f"  {p:6.3f}  {label}")
    print(f"  {prediction.end:6.3f}  <task complete>")
    return 0
