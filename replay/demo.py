"""``teleop demo``: the whole pipeline in one command, on the project's own fixtures.

1. ``teleop record`` listens on a free loopback port (its own process);
2. the synthetic demonstrator publishes scene-F t-shirt demonstrations live over zenoh
   (``teleop synth --publish``, its own process, faster than real time);
3. ``teleop info`` of what was recorded;
4. ``teleop learn`` on the recorded episodes (+ figures, KETF against the robot's t-shirt);
5. ``teleop replay`` of the learned knowledge on the simulated Baxter (+ rerun recording);
6. ``out/demo/report.md`` with the per-action table, the figures and the .rrd path.

Each stage runs as the user would run it, as a real ``python -m teleop`` subprocess, so the demo
exercises exactly the commands the README documents.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from teleop_aog.replay.errors import ReplayError


@dataclass(frozen=True)
class DemoOptions:
    """``demos`` scene-F demonstrations published at ``rate`` x real time; ``seed`` of the
    demonstrator; ``out`` the demo's directory; ``quiet`` prints only the report's path."""

    out: Path = Path("out/demo")
    demos: int = 6
    rate: float = 10.0
    seed: int = 0
    quiet: bool = False


def free_port() -> int:
    """A free TCP port on the loopback interface."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Stages:
    """Runs ``python -m teleop`` stages, echoing them, failing with the stage's own message."""

    def __init__(self, options: DemoOptions) -> None:
        self.options = options
        self.timings: list[tuple[str, float]] = []

    def say(self, text: str) -> None:
        if not self.options.quiet:
            print(text, flush=True)

    def command(self, *args: str) -> list[str]:
        return [sys.executable, "-m", "teleop_aog", *args]

    def run(self, name: str, *args: str) -> str:
        self.say(f"\n$ teleop {' '.join(args)}")
        t0 = time.perf_counter()
        done = subprocess.run(self.command(*args), capture_output=True, text=True)
        self.timings.append((name, time.perf_counter() - t0))
        if done.returncode != 0:
            raise ReplayError(f"`teleop {args[0]}` failed: {done.stderr.strip().splitlines()[-1] if done.stderr.strip() else done.returncode}")
        self.say(done.stdout.rstrip())
        return done.stdout


def _physical_garment_json(path: Path) -> Path:
    from teleop_aog.replay.plan import physical_description
    from teleop_aog.robot.garments import garment

    path.write_text(json.dumps(physical_description(garment("t-shirt")), indent=1))
    return path


def run_demo(options: DemoOptions = DemoOptions()) -> Path:
    """Run the pipeline (module docstring); returns the report's path."""
    out = options.out
    session, model, figures = out / "session", out / "model.json", out / "figures"
    rrd = out / "replay.rrd"
    if session.exists() and any(session.glob("*.mcap")):
        for old in session.glob("*.mcap"):  # a previous demo's episodes would be learned again
            old.unlink()
    out.mkdir(parents=True, exist_ok=True)
    stages = _Stages(options)
    endpoint = f"tcp/127.0.0.1:{free_port()}"

    stages.say(f"$ teleop record --out {session} --episodes {options.demos} --listen {endpoint} &")
    t0 = time.perf_counter()
    recorder = subprocess.Popen(
        stages.command("record", "--out", str(session), "--episodes", str(options.demos), "--listen", endpoint, "--quiet"),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        stages.run("synth --publish", "synth", "--scene", "F", "--demos", str(options.demos), "--seed", str(options.seed),
                   "--publish", "--rate", str(options.rate), "--connect", endpoint, "--quiet")
        rec_out, rec_err = recorder.communicate(timeout=60)
    except BaseException:
        recorder.kill()
        raise
    stages.timings.append(("record", time.perf_counter() - t0))
    if recorder.returncode != 0:
        raise ReplayError(f"`teleop record` failed: {rec_err.strip() or recorder.returncode}")
    stages.say(rec_out.rstrip())

    info = stages.run("info", "info", str(session))
    physical = _physical_garment_json(out / "t-shirt.physical.json")
    learned = stages.run("learn", "learn", str(session), "--out", str(model), "--figures", str(figures),
                         "--physical", str(physical))
    replayed = stages.run("replay", "replay", str(model), "--rrd", str(rrd))
    report = out / "report.md"
    report.write_text(_report(options, info, learned, replayed, figures, rrd, stages.timings))
    stages.say(f"\nreport: {report}")
    return report


def _report(options: DemoOptions, info: str, learned: str, replayed: str, figures: Path, rrd: Path,
            timings: list[tuple[str, float]]) -> str:
    pngs = sorted(figures.glob("*.png"))
    lines = [
        "# teleop demo",
        "",
        f"{options.demos} synthetic scene-F t-shirt demonstrations (seed {options.seed}) published live over "
        f"zenoh at {options.rate:g}x real time, recorded to MCAP, learned into an And-Or-Graph with per-action "
        "Gaussians and trajectories, and replayed on the simulated Baxter.",
        "",
        "## Replay on Baxter (teleop replay)",
        "",
        "```",
        replayed.strip(),
        "```",
        "",
        f"Rerun recording: `{rrd}` (open it with `rerun {rrd}`).",
        "",
        "## What was learned (teleop learn)",
        "",
        "```",
        learned.strip(),
        "```",
        "",
    ]
    lines += [f"![{p.stem}](figures/{p.name})" for p in pngs]
    lines += ["", "## What was recorded (teleop info)", "", "```", info.strip(), "```", "", "## Timings", ""]
    lines += [f"- {name}: {seconds:.1f} s" for name, seconds in timings]
    return "\n".join(lines) + "\n"
