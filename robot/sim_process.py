"""The simulated Baxter with its world stepped in a process of its own, one control cycle
behind the controller: :class:`ProcessBaxter`, for online control at the wall clock
(``teleop replay --live``).

Why: pybullet holds Python's GIL through ``stepSimulation``. A cloth's step can take most of
a 1/120 s control cycle, and while it runs no zenoh callback and no IK can run in that process
(docs/benchmarks.md "Robot and live control" and docs/replay.md "Live teleoperation" have the
measurements). Here a child process owns the whole world (:class:`robot.sim.PybulletBaxter`:
table, Baxter, cloth), and this process a model of Baxter alone (``SimConfig.world =
"kinematic"``) for the IK, the fingertips and the commanded joints. :meth:`ProcessBaxter.servo`
hands cycle k's joint commands to the child and returns at once; the child steps while this
process builds cycle k+1; the next call waits for step k first. So the steps run in the
order and with the commands a :class:`PybulletBaxter` would get (the cloth ends where it would,
``tests/robot/test_sim_process.py``), on two cores, and the controller is free between cycles.

Everything that reads the world (:meth:`grasp`, :meth:`release`, :meth:`state`,
:meth:`cloth_model`) or moves it in blocking calls (:meth:`move`, :meth:`home`, :meth:`wait`)
waits for the step in flight, then runs in the child, and the arms' commanded joints come
back into the model. Observers get the child's states, sampled there at their periods. An
error in the child (a cloth blow-up) is raised here by the next call; a child that dies is a
:class:`RobotError` naming its exit code. The child is owned by a
:class:`utils.child_process.ChildProcess`: a session of its own, SIGINT ignored (Ctrl-C reaches
the controller, which stops the child), dead with its parent, always reaped.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
from collections.abc import Mapping

import numpy as np

from teleop_aog.robot.driver import ARMS, ClothModel, Driver, MoveReport, RobotState
from teleop_aog.robot.errors import RobotError
from teleop_aog.robot.sim import PybulletBaxter, SimConfig
from teleop_aog.utils.child_process import ChildProcess

#: How long connecting (the child's world built and settled) may take, s.
CONNECT_TIMEOUT_S = 120.0
#: How long a closing child may take to answer and end by itself (then SIGTERM, and SIGKILL
#: as long again later), s.
CLOSE_GRACE_S = 10.0


def _serve(config: SimConfig, conn) -> None:
    """The child: build the world, then run each request ``(name, args)`` on it and answer
    ``("ok", result, states)`` or ``("error", exception, states)`` until ``close`` or the
    pipe's end. ``states`` are the states sampled since the last answer for the observers,
    at the one period ``observe`` last set (none before)."""
    states: list[RobotState] = []
    driver = PybulletBaxter(config)
    try:
        driver.connect()
    except Exception as exc:  # noqa: BLE001 - reported to the parent, whatever it is
        conn.send(("error", _portable(exc), []))
        return
    conn.send(("ok", _joints(driver), []))
    try:
        while True:
            try:
                name, args = conn.recv()
            except EOFError:
                return
            if name == "close":
                conn.send(("ok", None, []))
                return
            try:
                if name == "observe":  # one sampler: a new period replaces the old
                    driver.remove_observer(states.append)
                    driver.add_observer(states.append, *args)
                    result = None
                else:
                    result = getattr(driver, name)(*args)
                    if name in ("move", "home", "wait"):
                        result = (result, _joints(driver))
                reply = ("ok", result, list(states))
            except Exception as exc:  # noqa: BLE001 - reported to the parent, whatever it is
                reply = ("error", _portable(exc), list(states))
            states.clear()
            conn.send(reply)
    finally:
        driver.disconnect()


def _joints(driver: PybulletBaxter) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    return {arm: driver.joint_state(arm) for arm in ARMS}


def _portable(exc: Exception) -> Exception:
    """``exc`` if it survives pickling, else a RobotError with its text."""
    import pickle

    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:  # noqa: BLE001
        return RobotError(f"{type(exc).__name__}: {exc}")


class ProcessBaxter(Driver):
    """:class:`robot.sim.PybulletBaxter` with the world in a child process (module docstring).

    The same :class:`SimConfig`; ``garment``, ``workspace`` and the IK are the model's, which
    share the child's config; ``state().time_s`` is the world's clock.
    """

    def __init__(self, config: SimConfig = SimConfig()):
        if config.world == "kinematic":
            raise RobotError("ProcessBaxter: the child needs a world with a cloth (deformable or legacy)")
        self.config = config
        self.model = PybulletBaxter(dataclasses.replace(config, world="kinematic", settle_s=0.0))
        self.garment, self.workspace = self.model.garment, self.model.workspace
        self._child: ChildProcess | None = None
        self._conn = None
        self._pending = False
        self._observe_s: float | None = None

    # -- lifecycle -----------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._child is not None

    @property
    def pid(self) -> int | None:
        """The world process's id while connected."""
        return None if self._child is None else self._child.pid

    def connect(self) -> None:
        if self.connected:
            return
        self._conn, child = multiprocessing.get_context("spawn").Pipe()
        self._child = ChildProcess.spawn(_serve, (self.config, child), name="teleop-aog world", grace_s=CLOSE_GRACE_S)
        child.close()
        try:
            self.model.connect()
            if not self._conn.poll(CONNECT_TIMEOUT_S):
                raise RobotError(f"ProcessBaxter: the world was not up after {CONNECT_TIMEOUT_S:g} s")
            self._hold(self._answer())
        except BaseException:
            self.disconnect()
            raise

    def disconnect(self) -> None:
        if self._child is None:
            return
        child, self._child = self._child, None
        try:
            if child.running:
                self._pending = False
                try:
                    self._conn.send(("close", ()))
                    if self._conn.poll(CLOSE_GRACE_S):
                        self._conn.recv()
                except (OSError, EOFError):
                    pass
            child.wait(CLOSE_GRACE_S)  # asked to close: it disconnects its world and ends
            child.stop()
        finally:
            self._conn.close()
            self.model.disconnect()

    # -- talking to the child ----------------------------------------------------------------
    def _answer(self):
        """The child's answer to the request in flight: its result, its states delivered to
        the observers; its error raised."""
        try:
            status, result, states = self._conn.recv()
        except (EOFError, OSError):
            raise RobotError(f"the simulation's world process died (exit code {self._child.wait(5.0)})") from None
        for state in states:
            self._deliver(state)
        if status == "error":
            raise result
        return result

    def _settle(self) -> None:
        """Wait for the step in flight, if any."""
        if self._pending:
            self._pending = False
            self._answer()

    def _call(self, name: str, *args):
        self._require()
        self._settle()
        self._conn.send((name, args))
        return self._answer()

    def _hold(self, joints: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> None:
        """Put the model's arms where the child's are (after a blocking move in the child)."""
        self.model.servo({arm: (q, np.zeros(7)) for arm, (q, _) in joints.items()})

    # -- Driver: the world's side --------------------------------------------------------
    def servo(self, commands: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> None:
        """Hand this cycle's commands to the child after the last step finished; returns while
        the child steps."""
        self._require()
        self.model.servo(commands)
        self._settle()
        self._conn.send(("servo", ({arm: (np.asarray(q, dtype=float), np.asarray(dq, dtype=float))
                                    for arm, (q, dq) in commands.items()},)))
        self._pending = True

    def grasp(self, arm: str) -> tuple[int, ...]:
        self.model.grasp(arm)
        return self._call("grasp", arm)

    def release(self, arm: str) -> tuple[int, ...]:
        self.model.release(arm)
        return self._call("release", arm)

    def move(self, paths) -> MoveReport:
        report, joints = self._call("move", paths)
        self._hold(joints)
        return report

    def home(self, arms=ARMS) -> None:
        _, joints = self._call("home", tuple(arms))
        self._hold(joints)

    def wait(self, seconds: float) -> None:
        _, joints = self._call("wait", seconds)
        self._hold(joints)

    def state(self, links: bool = True) -> RobotState:
        return self._call("state", links)

    def cloth_model(self) -> ClothModel:
        return self._call("cloth_model")

    # -- Driver: the model's side (this process) ---------------------------------------------
    @property
    def control_period(self) -> float:
        return self.model.control_period

    @property
    def grasp_radius(self) -> float:
        return self.model.grasp_radius

    def joint_state(self, arm: str) -> tuple[np.ndarray, np.ndarray]:
        return self.model.joint_state(arm)

    def joint_limits(self, arm: str) -> tuple[np.ndarray, np.ndarray]:
        return self.model.joint_limits(arm)

    def motion_limits(self, arm: str):
        return self.model.motion_limits(arm)

    def solve_ik(self, arm: str, position, seed: np.ndarray | None = None):
        return self.model.solve_ik(arm, position, seed)

    def tip(self, arm: str) -> np.ndarray:
        return self.model.tip(arm)

    # -- observers: the child samples, this process calls back ----------------------------------
    def add_observer(self, callback, period_s: float) -> None:
        """As :meth:`Driver.add_observer`; the child samples states at the shortest period asked,
        and a step's state reaches the observers with the child's next answer (one cycle late)."""
        super().add_observer(callback, period_s)
        if self._observe_s is None or period_s < self._observe_s:
            self._observe_s = period_s
            self._call("observe", period_s)

    def _deliver(self, state: RobotState) -> None:
        for entry in self._observers:
            if state.time_s - entry[2] >= entry[1] - 1e-9:
                entry[2] = state.time_s
                entry[0](state)
