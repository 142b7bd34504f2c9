"""``teleop demo``: the whole pipeline in one command, on the project's own fixtures.

    from teleop_aog.study.demo import DemoOptions, run_demo
    run_demo(DemoOptions(out=Path("/tmp/demo"), demos=4))      # -> /tmp/demo/report.md

1. record: the recorder's engine (:func:`recorder.record.record`) listens on a free loopback
   port, in a thread, with a zenoh session of its own;
2. synth --publish: the synthetic demonstrator (:func:`fixtures.synth.publish`) publishes
   scene-F t-shirt demonstrations live over zenoh from a second session into it, faster than
   real time;
3. info of what was recorded (:func:`recorder.reader.info`);
4. learn on the recorded episodes (+ figures, KETF against the robot's t-shirt);
5. replay of the learned knowledge on the simulated Baxter (+ rerun recording);
6. ``<out>/report.md`` with the per-action table, the figures embedded as images, and the .rrd path.

Each stage calls the library function its ``teleop`` verb calls and prints, after the command a
user would type for it, what that verb prints, with the verb's own formatting functions; the
report is built from the returned data with the same functions.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from teleop_aog.fixtures.synth import SynthConfig
from teleop_aog.learner.model import Model
from teleop_aog.recorder.reader import FileInfo
from teleop_aog.recorder.record import BackgroundRecorder, RecordOptions, RecordResult
from teleop_aog.replay.execute import ReplayReport
from teleop_aog.study.errors import StudyError

#: The demo's scene: F has every feature (grasp points and full trajectories).
SCENE = "F"
#: How long the recorder may take, after the demonstrator's last message, to see the last episode end, s.
RECORD_FINISH_TIMEOUT_S = 60.0


@dataclass(frozen=True)
class DemoOptions:
    """``demos`` scene-F demonstrations published at ``rate`` x real time; ``seed`` of the
    demonstrator; ``out`` the demo's directory; ``quiet`` prints only the report's path."""

    out: Path = Path("out/demo")
    demos: int = 6
    rate: float = 10.0
    seed: int = 0
    quiet: bool = False


def check_options(options: DemoOptions) -> None:
    """Refuse options that cannot work, naming the flag (pure); StudyError."""
    if options.demos < 1:
        raise StudyError(f"--demos must be at least 1, got {options.demos}")
    if not options.rate > 0:
        raise StudyError(f"--rate must be positive, got {options.rate}")


@dataclass(frozen=True)
class DemoPaths:
    """Where the demo writes, all under ``out``."""

    out: Path

    @property
    def session(self) -> Path:
        return self.out / "session"

    @property
    def model(self) -> Path:
        return self.out / "model.json"

    @property
    def figures(self) -> Path:
        return self.out / "figures"

    @property
    def physical(self) -> Path:
        return self.out / "t-shirt.physical.json"

    @property
    def rrd(self) -> Path:
        return self.out / "replay.rrd"

    @property
    def report(self) -> Path:
        return self.out / "report.md"


@dataclass(frozen=True)
class DemoRun:
    """What the stages returned, for the report; ``timings`` (stage, wall seconds) in order."""

    infos: list[FileInfo]
    model: Model
    figures: list[Path]
    replayed: ReplayReport
    timings: list[tuple[str, float]]


class _Stages:
    """Echoes each stage as the command a user would type, then its output; times it."""

    def __init__(self, quiet: bool, timings: list[tuple[str, float]]) -> None:
        self.quiet = quiet
        self.timings = timings

    def say(self, text: str) -> None:
        if not self.quiet:
            print(text, flush=True)

    @contextlib.contextmanager
    def stage(self, name: str, command: str) -> Iterator[None]:
        self.say(f"\n$ teleop {command}")
        t0 = time.perf_counter()
        yield
        self.timings.append((name, time.perf_counter() - t0))


def run_demo(options: DemoOptions = DemoOptions()) -> Path:
    """Run the pipeline (module docstring) into ``options.out``; returns the report's path.

    Episodes a previous demo left in ``<out>/session`` are deleted first (they would be learned
    again). Each stage's own error (RecorderError, FixturesError, LearnerError, RobotError,
    StudyError) stops the demo.
    """
    check_options(options)
    paths = DemoPaths(options.out)
    for old in paths.session.glob("*.mcap"):
        old.unlink()
    paths.out.mkdir(parents=True, exist_ok=True)
    timings: list[tuple[str, float]] = []
    stages = _Stages(options.quiet, timings)
    _record_live(options, paths, stages)
    infos = _info(paths, stages)
    model, figures = _learn(paths, stages)
    replayed = _replay(paths, stages)
    paths.report.write_text(report_markdown(options, paths, DemoRun(infos, model, figures, replayed, timings)))
    stages.say(f"\nreport: {paths.report}")
    return paths.report


# -- 1 and 2: record while the demonstrator publishes --------------------------------------
def _record_live(options: DemoOptions, paths: DemoPaths, stages: _Stages) -> RecordResult:
    """Record ``options.demos`` episodes into ``paths.session`` while the synthetic
    demonstrator publishes them live, from another zenoh session, to a free loopback port."""
    from teleop_aog.fixtures.synth import check_config, publish
    from teleop_aog.recorder.record import validate_options
    from teleop_aog.recorder.session import ZenohOptions, loopback_endpoint
    from teleop_aog.recorder.status import format_summary
    from teleop_aog.utils.ports import free_port

    endpoint = loopback_endpoint(free_port())
    recording = RecordOptions(out_dir=paths.session, episodes=options.demos, zenoh=ZenohOptions(listen=(endpoint,)))
    synth = SynthConfig(scenes=(SCENE,), demos=options.demos, garment="t-shirt", seed=options.seed, rate=options.rate,
                        quiet=True)
    validate_options(recording)
    check_config(synth)
    stages.say(f"$ teleop record --out {paths.session} --episodes {options.demos} --listen {endpoint} &")
    t0 = time.perf_counter()
    with BackgroundRecorder(recording) as recorder:
        with stages.stage("synth --publish", f"synth --scene {SCENE} --demos {options.demos} --seed {options.seed} "
                                             f"--publish --rate {options.rate} --connect {endpoint} --quiet"):
            t_publish = time.monotonic()
            delivered = publish(synth, ZenohOptions(connect=(endpoint,)))
            stages.say(delivered.summary(synth.rig, time.monotonic() - t_publish))
        result = recorder.finish(RECORD_FINISH_TIMEOUT_S, wait=True)
    stages.timings.append(("record", time.perf_counter() - t0))
    stages.say(format_summary(result))
    return result


# -- 3, 4, 5: info, learn, replay ---------------------------------------------------------
def _info(paths: DemoPaths, stages: _Stages) -> list[FileInfo]:
    from teleop_aog.recorder.reader import find_recordings, info

    with stages.stage("info", f"info {paths.session}"):
        infos = [info(path) for path in find_recordings(paths.session)]
        stages.say(info_text(infos))
    return infos


def _learn(paths: DemoPaths, stages: _Stages) -> tuple[Model, list[Path]]:
    from teleop_aog.learner.figures import write_figures
    from teleop_aog.learner.learn import LearnOptions, learn_from_episodes, load_episodes
    from teleop_aog.learner.model import save_model
    from teleop_aog.replay.physical import physical_description
    from teleop_aog.robot.garments import garment

    physical = physical_description(garment("t-shirt"))
    paths.physical.write_text(json.dumps(physical, indent=1))  # what --physical would read
    command = f"learn {paths.session} --out {paths.model} --figures {paths.figures} --physical {paths.physical}"
    with stages.stage("learn", command):
        options = LearnOptions(physical=physical, physical_source=str(paths.physical))
        model = learn_from_episodes(load_episodes([paths.session]), options)
        save_model(model, paths.model)
        figures = write_figures(model, paths.figures)
        stages.say(learn_text(model, paths.model, figures))
    return model, figures


def _replay(paths: DemoPaths, stages: _Stages) -> ReplayReport:
    from teleop_aog.replay.run import ReplayRequest, format_replay, replay_source

    with stages.stage("replay", f"replay {paths.model} --rrd {paths.rrd}"):
        report = replay_source(ReplayRequest(source=paths.model, rrd=paths.rrd))
        stages.say(format_replay(report))
    return report


# -- the report ---------------------------------------------------------------------------
def info_text(infos: list[FileInfo]) -> str:
    """What ``teleop info DIR`` prints for readable recordings: each file, then the total."""
    from teleop_aog.recorder.reader import format_info, format_total

    text = "\n\n".join(format_info(i) for i in infos)
    return text + ("\n\n" + format_total(infos) if len(infos) > 1 else "")


def learn_text(model: Model, path: Path, figures: list[Path]) -> str:
    """What ``teleop learn --figures`` prints for one model: its summary, then the figures."""
    from teleop_aog.learner.report import summary

    return summary(model, str(path)) + "\n\n" + "\n".join(f"figure: {fig}" for fig in figures)


#: What each of the learner's figures shows (``learner.figures.write_figures``), by its name after ``<scene>_``.
FIGURE_CAPTIONS = {
    "grasp_points": "Grasp (o) and landing (x) points of every demonstration with their 2-sd Gaussians (the paper's Fig. 3a)",
    "trajectories": "Demonstrated (thin) and estimated (thick) hand trajectories, from above and from the side (Fig. 3b)",
    "aog": "The T-AOG with its Or-branch probabilities (Fig. 5)",
}


def figure_markdown(figures: list[Path], base: Path) -> list[str]:
    """Each figure embedded as an image (its path relative to ``base``, where the report is),
    with its caption below it, one paragraph each."""
    lines = []
    for fig in sorted(figures):
        caption = FIGURE_CAPTIONS.get(fig.stem.partition("_")[2], fig.stem)
        lines += [f"![{caption}]({Path(os.path.relpath(fig, base)).as_posix()})", "", f"*{caption}.*", ""]
    return lines


def report_markdown(options: DemoOptions, paths: DemoPaths, run: DemoRun) -> str:
    """``report.md``: what was replayed, learned and recorded, the figures, the stages' timings."""
    from teleop_aog.replay.run import format_replay

    lines = [
        "# teleop demo",
        "",
        f"{options.demos} synthetic scene-{SCENE} t-shirt demonstrations (seed {options.seed}) published live over "
        f"zenoh at {options.rate:g}x real time, recorded to MCAP, learned into an And-Or-Graph with per-action "
        "Gaussians and trajectories, and replayed on the simulated Baxter.",
        "",
        "## Replay on Baxter (teleop replay)",
        "",
        "```",
        format_replay(run.replayed),
        "```",
        "",
        f"Rerun recording: `{paths.rrd}` (open it with `rerun {paths.rrd}`).",
        "",
        "## What was learned (teleop learn)",
        "",
        "```",
        learn_text(run.model, paths.model, run.figures),
        "```",
        "",
    ]
    lines += ["### Figures", ""] + figure_markdown(run.figures, paths.report.parent)
    lines += ["## What was recorded (teleop info)", "", "```", info_text(run.infos), "```", "", "## Timings", ""]
    lines += [f"- {name}: {seconds:.1f} s" for name, seconds in run.timings]
    return "\n".join(lines) + "\n"
