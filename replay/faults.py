"""Fault injection in simulation, and the evaluation of open-loop against closed-loop execution
under it (docs/replay.md "Faults").

:class:`FaultyDriver` wraps the simulated Baxter behind the same :class:`robot.driver.Driver`
seam, so neither executor knows it is there. Faults (:class:`FaultConfig`, seeded):

- ``slip``: the first ``slip_first`` grasps that hold cloth slip, and every later one with
  probability ``slip_p``: after the fingertip
  has travelled a distance drawn from ``slip_after_m``, the cloth falls out of the closed
  gripper (its anchors go, :meth:`robot.sim.PybulletBaxter.drop`), which does not notice.
- ``nudge``: once, after the ``k``-th execution ends (``k`` drawn from ``after``; an execution
  ends when the arms go home), the garment is pushed rigidly across the table: a shift drawn
  from ``nudge_m`` in a random direction and a yaw drawn from ``nudge_deg`` either way
  (:meth:`robot.sim.PybulletBaxter.nudge`).
- ``landing``: once, the ``k``-th carry (a move with a gripper closed; ``k`` drawn from
  ``after``) lands ``landing_m`` off, in a random direction in the table plane: the offset is
  blended in along the carry (0 at the grasp, all of it at the release).

:func:`run_fault_trial` runs one seeded trial of a model on a fresh simulated garment, open-loop
(:func:`replay.execute.replay_model`) or closed-loop (:func:`replay.closed_loop.run_closed_loop`),
and scores both the same way: R, the mean fold error, and task completion (the S-AOG's goal
fluents perceived on the cloth at the end), into a :class:`FaultTrialResult`;
:func:`fault_table` summarises many.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import RigidTransform, Rotation

from teleop_aog.replay.errors import ReplayError
from teleop_aog.robot.driver import ARMS, CartesianPath, Driver

FAULTS = ("none", "slip", "nudge", "landing")


@dataclass(frozen=True)
class FaultConfig:
    """Which fault and how (module docstring); ``seed`` draws everything random."""

    kind: str = "none"
    seed: int = 0
    slip_p: float = 0.5
    slip_first: int = 0
    slip_after_m: tuple[float, float] = (0.03, 0.12)
    nudge_m: tuple[float, float] = (0.03, 0.06)
    nudge_deg: tuple[float, float] = (3.0, 10.0)
    landing_m: float = 0.05
    after: tuple[int, ...] = (1, 2)

    def __post_init__(self) -> None:
        if self.kind not in FAULTS:
            raise ReplayError(f"fault {self.kind!r}: expected one of {', '.join(FAULTS)}")


class FaultyDriver(Driver):
    """A :class:`robot.sim.PybulletBaxter` with a fault injected (module docstring); every other
    call goes to it unchanged. ``events`` lists what was injected, with the simulated time."""

    def __init__(self, inner, config: FaultConfig) -> None:
        self.inner, self.fault = inner, config
        self.rng = np.random.default_rng(config.seed)
        self.events: list[str] = []
        self._closed = {arm: False for arm in ARMS}
        self._k = int(self.rng.choice(config.after))
        self._homes = 0
        self._carries = 0
        self._grasps = 0
        self._slips: dict[str, list] = {}

    # -- what the executors see --------------------------------------------------------------
    @property
    def workspace(self):
        return self.inner.workspace

    @property
    def garment(self):
        return self.inner.garment

    @property
    def grasp_radius(self) -> float:
        return self.inner.grasp_radius

    @property
    def connected(self) -> bool:
        return self.inner.connected

    def connect(self) -> None:
        self.inner.connect()

    def disconnect(self) -> None:
        self.inner.disconnect()

    def add_observer(self, callback, period_s: float) -> None:
        self.inner.add_observer(callback, period_s)

    def remove_observer(self, callback) -> None:
        self.inner.remove_observer(callback)

    def state(self, links: bool = True):
        return self.inner.state(links)

    def cloth_model(self):
        return self.inner.cloth_model()

    def wait(self, seconds: float) -> None:
        self.inner.wait(seconds)

    @property
    def control_period(self) -> float:
        return self.inner.control_period

    def joint_state(self, arm: str):
        return self.inner.joint_state(arm)

    def joint_limits(self, arm: str):
        return self.inner.joint_limits(arm)

    def motion_limits(self, arm: str):
        return self.inner.motion_limits(arm)

    def solve_ik(self, arm: str, position, seed=None):
        return self.inner.solve_ik(arm, position, seed)

    def tip(self, arm: str):
        return self.inner.tip(arm)

    def servo(self, commands) -> None:
        self.inner.servo(commands)

    # -- where the faults are ---------------------------------------------------------------
    def _now(self) -> float:
        return self.inner.time_s

    def grasp(self, arm: str) -> tuple[int, ...]:
        nodes = self.inner.grasp(arm)
        self._closed[arm] = True
        if nodes and self.fault.kind == "slip":
            self._grasps += 1
            if self._grasps <= self.fault.slip_first or self.rng.random() < self.fault.slip_p:
                self._arm_slip(arm, float(self.rng.uniform(*self.fault.slip_after_m)))
        return nodes

    def _arm_slip(self, arm: str, after_m: float) -> None:
        """Watch ``arm``'s fingertip; once it has travelled ``after_m``, the cloth slips out."""
        watch = {"last": self.inner.tip(arm), "travel": 0.0, "done": False}

        def observe(state) -> None:
            if watch["done"]:
                return
            tip = state.tips[arm]
            watch["travel"] += float(np.linalg.norm(tip - watch["last"]))
            watch["last"] = tip
            if watch["travel"] >= after_m:
                watch["done"] = True
                lost = self.inner.drop(arm)
                self.events.append(f"{self._now():.2f} s: {arm} grasp slipped after {watch['travel'] * 100:.1f} cm "
                                   f"({len(lost)} nodes lost)")

        self._slips[arm] = [observe, watch]
        self.inner.add_observer(observe, self.inner.control_period)

    def _stop_watching(self, arm: str) -> None:
        entry = self._slips.pop(arm, None)
        if entry is not None:
            entry[1]["done"] = True
            self.inner.remove_observer(entry[0])

    def release(self, arm: str) -> tuple[int, ...]:
        self._stop_watching(arm)
        self._closed[arm] = False
        return self.inner.release(arm)

    def move(self, paths: Mapping[str, CartesianPath]):
        carrying = [arm for arm in paths if self._closed.get(arm)]  # an unknown arm: the inner driver's RobotError
        if carrying:
            self._carries += 1
            if self.fault.kind == "landing" and self._carries == self._k:
                paths = self._offset(paths, carrying)
        return self.inner.move(paths)

    def _offset(self, paths: Mapping[str, CartesianPath], arms: list[str]) -> dict[str, CartesianPath]:
        angle = float(self.rng.uniform(0.0, 2 * np.pi))
        offset = self.fault.landing_m * np.array([np.cos(angle), np.sin(angle), 0.0])
        out = dict(paths)
        for arm in arms:
            pts = np.asarray(paths[arm].points, dtype=float)
            arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
            s = arc / arc[-1] if arc[-1] > 0 else np.ones(len(pts))
            out[arm] = CartesianPath(pts + s[:, None] * offset, paths[arm].speed)
        self.events.append(f"{self._now():.2f} s: carry {self._carries} ({', '.join(arms)}) lands "
                           f"{self.fault.landing_m * 100:.0f} cm off toward {np.degrees(angle):.0f} deg")
        return out

    def home(self, arms=ARMS) -> None:
        self.inner.home(arms)
        self._homes += 1
        if self.fault.kind == "nudge" and self._homes == self._k:
            shift = float(self.rng.uniform(*self.fault.nudge_m))
            direction = float(self.rng.uniform(0.0, 2 * np.pi))
            yaw = float(self.rng.uniform(*self.fault.nudge_deg)) * float(self.rng.choice([-1.0, 1.0]))
            move = RigidTransform.from_components([shift * np.cos(direction), shift * np.sin(direction), 0.0],
                                                  Rotation.from_euler("z", yaw, degrees=True))
            self.inner.nudge(move)
            self.inner.wait(0.3)  # let it settle where it lies
            self.events.append(f"{self._now():.2f} s: garment nudged {shift * 100:.1f} cm toward "
                               f"{np.degrees(direction):.0f} deg, yaw {yaw:+.1f} deg")


# -- the evaluation ---------------------------------------------------------------------------------


@dataclass
class FaultTrialResult:
    """One trial: the fault and its seed, the mode (``open`` or ``closed``), R, the mean fold
    error (m), whether the task completed, the retries (closed loop), the actions executed,
    what was injected, times (s), and an error if the run failed."""

    fault: str
    seed: int
    mode: str
    reduction: float = float("nan")
    fold_error_m: float | None = None
    completed: bool = False
    retries: int = 0
    actions: list[str] = field(default_factory=list)
    events: list[str] = field(default_factory=list)
    sim_seconds: float = 0.0
    wall_seconds: float = 0.0
    error: str | None = None

    def to_json(self) -> dict:
        return dict(self.__dict__)


def run_fault_trial(model, fault: FaultConfig, mode: str, sim=None) -> FaultTrialResult:
    """One seeded trial of ``model`` (module docstring) on a fresh simulated Baxter (``sim``: a
    :class:`robot.sim.SimConfig`, default the model's garment)."""
    from teleop_aog.replay.closed_loop import ClosedLoopOptions, perceived, physical_parts, run_closed_loop, task_complete
    from teleop_aog.replay.execute import ReplayOptions, replay_model
    from teleop_aog.robot.errors import RobotError
    from teleop_aog.robot.perception import PerceptionConfig
    from teleop_aog.robot.sim import PybulletBaxter, SimConfig

    if mode not in ("open", "closed"):
        raise ReplayError(f"mode {mode!r}: expected open or closed")
    result = FaultTrialResult(fault.kind, fault.seed, mode)
    wall0 = time.perf_counter()
    inner = PybulletBaxter(sim or SimConfig(garment=model.garment.type))
    try:
        with inner:
            driver = FaultyDriver(inner, fault)
            t0 = inner.time_s
            if mode == "closed":
                report = run_closed_loop(model, driver, ClosedLoopOptions())
                result.reduction, result.fold_error_m, result.completed = report.size_reduction, report.fold_error_m, report.completed
                result.retries = sum(s.retries for s in report.steps)
                result.actions = report.labels
            else:
                report = replay_model(model, driver, ReplayOptions())
                parts = physical_parts(model, driver.garment)
                _, state = perceived(driver, parts, PerceptionConfig())
                goal = {parts.of[p]: v for p, v in model.saog.goal.items() if p in parts.of}
                result.reduction, result.fold_error_m = report.size_reduction, report.fold_error_m
                result.completed = task_complete(goal, {p: f.value for p, f in state.items()})
                result.actions = report.labels
            result.sim_seconds = inner.time_s - t0
            result.events = list(driver.events)
    except RobotError as exc:
        result.error = str(exc)
    result.wall_seconds = time.perf_counter() - wall0
    return result


def fault_table(results: list[FaultTrialResult]) -> str:
    """Per fault, open against closed loop: trials, R (mean +- sd), fold error (mean, cm), task
    completion (%), retries per trial (closed loop), failed runs."""
    head = f"{'fault':<8} {'mode':<7} {'trials':>6} {'R':>13} {'fold error':>11} {'complete':>9} {'retries':>8} {'errors':>6}"
    rows = [head, "-" * len(head)]
    for fault in FAULTS:
        for mode in ("open", "closed"):
            mine = [r for r in results if r.fault == fault and r.mode == mode]
            if not mine:
                continue
            ok = [r for r in mine if r.error is None]
            r_vals = np.array([r.reduction for r in ok]) if ok else np.array([np.nan])
            errs = [r.fold_error_m for r in ok if r.fold_error_m is not None]
            err = f"{100 * np.mean(errs):.1f} cm" if errs else "-"
            done = 100.0 * sum(r.completed for r in ok) / len(mine)
            rows.append(f"{fault:<8} {mode:<7} {len(mine):>6} {np.mean(r_vals):>6.3f} +- {np.std(r_vals):.3f} {err:>11} "
                        f"{done:>8.0f}% {np.mean([r.retries for r in ok]) if ok else 0:>8.2f} {len(mine) - len(ok):>6}")
    return "\n".join(rows)
