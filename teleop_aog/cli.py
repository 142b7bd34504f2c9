"""``teleop``: parse the command line, run one verb, turn errors into exit codes.

Exit codes (docs/design.md): 0 success, 2 bad input (one line naming the file and the problem, no
traceback), 1 anything else. Every stage package has one error root; an instance of any of them
is "bad input". An ``OSError`` is the environment (a full disk, a permission): one line naming
the file, exit 1. Anything else is a bug: one line, exit 1, and the traceback only with
``--debug``. A verb stopped by a signal has its own codes (``teleop_aog.utils.stopping``).
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
import traceback

from teleop_aog import __version__, verbs

# Stage packages' error roots, imported lazily by dotted name so the CLI stays light.
_ERROR_ROOTS = (
    "teleop_aog.recorder.errors:RecorderError",
    "teleop_aog.learner.errors:LearnerError",
    "teleop_aog.robot.errors:RobotError",
    "teleop_aog.replay.errors:ReplayError",
    "teleop_aog.viewer.errors:ViewerError",
    "teleop_aog.study.errors:StudyError",
    "teleop_aog.rig.errors:RigError",
    "teleop_aog.fixtures.errors:FixturesError",
)


def _verb_modules() -> list:
    names = sorted(m.name for m in pkgutil.iter_modules(verbs.__path__) if not m.name.startswith("_"))
    return [importlib.import_module(f"teleop_aog.verbs.{name}") for name in names]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="teleop",
        description="VR demonstrations -> MCAP -> And-Or-Graph knowledge -> a simulated Baxter.",
    )
    parser.add_argument("--version", action="version", version=f"teleop-aog {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks for unexpected errors")
    sub = parser.add_subparsers(dest="verb", metavar="VERB", required=True)
    for module in _verb_modules():
        name = module.__name__.rsplit(".", 1)[1]
        p = sub.add_parser(
            name,
            help=module.HELP,
            description=module.__doc__,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def _bad_input_types() -> tuple[type[BaseException], ...]:
    found = []
    for spec in _ERROR_ROOTS:
        module_name, attr = spec.split(":")
        try:
            module = importlib.import_module(module_name)
        except ImportError:
            continue
        found.append(getattr(module, attr))
    return tuple(found)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print("teleop: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except Exception as exc:  # the one place errors become exit codes
        if isinstance(exc, _bad_input_types()):
            print(f"teleop {args.verb}: {exc}", file=sys.stderr)
            return 2
        if isinstance(exc, OSError) and exc.strerror:  # the environment (a full disk, permissions): one line
            where = f"{exc.filename}: " if exc.filename else ""
            print(f"teleop {args.verb}: {where}{exc.strerror}", file=sys.stderr)
            if args.debug:
                traceback.print_exc()
            return 1
        if args.debug:
            traceback.print_exc()
        print(f"teleop {args.verb}: unexpected error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
