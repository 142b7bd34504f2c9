"""Simulated cameras on the replayed Baxter: its head camera and both wrist (hand) cameras,
rendered by pybullet from the robot's own camera links (docs/replay.md "Cameras").

:class:`SimCameras` keeps a pybullet client of its own (DIRECT) holding a copy of Baxter and a
visual-only table, so it renders beside any driver (:class:`robot.sim.PybulletBaxter`, or
:class:`robot.sim_process.ProcessBaxter`, whose world is in another process) from a sampled
:class:`robot.driver.RobotState`: the copy's joints are set to the state's, the cloth is drawn
as a visual mesh of the state's nodes (pybullet's renderer draws no soft body; face-up and
face-down triangles in :mod:`robot.render`'s two colours), and each camera looks along its link:

- ``left_wrist`` / ``right_wrist``: at ``<arm>_hand_camera_link``, looking along the link's +z
  (down the gripper when it points down), the link's -y up in the picture (the optical frame);
- ``head``: at ``head_camera_link`` (Baxter's screen), looking at the garment's origin on the
  table (the simulated head does not tilt; the real one's camera looks ahead, over the table).

The same copy gives :meth:`SimCameras.poses`: every camera's and fingertip's pose in the world,
what a replay's robot data records as end-effector poses and tf.

The renderer is pybullet's TinyRenderer (CPU) by default; ``renderer="auto"`` uses the
hardware OpenGL renderer (pybullet's EGL plugin) where a GPU device is present and the plugin
loads, else TinyRenderer; :attr:`SimCameras.renderer` says which one renders.
"""

from __future__ import annotations

import glob
import math
import os
from dataclasses import dataclass

import numpy as np

from teleop_aog.robot import baxter as baxter_mod
from teleop_aog.robot._quiet import quiet_output, quiet_stdout
from teleop_aog.robot.driver import ARMS, RobotState
from teleop_aog.robot.errors import RobotError
from teleop_aog.robot.render import FACE_DOWN, FACE_UP, LIFT

#: The cameras, by name, and the Baxter link each sits on.
CAMERA_LINKS = {"head": "head_camera_link", "left_wrist": "left_hand_camera_link",
                "right_wrist": "right_hand_camera_link"}
CAMERAS = tuple(CAMERA_LINKS)
#: The near clipping plane per camera, m: the head camera sits on Baxter's screen, whose mesh
#: it would otherwise see from inside.
NEAR_M = {"head": 0.12, "left_wrist": 0.02, "right_wrist": 0.02}
#: The renderers :class:`CameraConfig` takes.
RENDERERS = ("tiny", "hardware", "auto")
_TABLE_RGBA = (0.6, 0.45, 0.3, 1.0)


@dataclass(frozen=True)
class CameraConfig:
    """Which cameras render, how often and how big.

    ``cameras`` names from :data:`CAMERAS` (empty: none); ``hz`` frames a second per camera
    (robot time); ``width`` x ``height`` pixels (even: video encoders halve them); ``fov_deg``
    the vertical field of view; ``far_m`` the far clipping plane (the near one:
    :data:`NEAR_M`); ``renderer``
    ``tiny`` (TinyRenderer, CPU), ``hardware`` (OpenGL through pybullet's EGL plugin; an error
    if it does not load) or ``auto`` (hardware where a GPU device is present, else tiny).
    """

    cameras: tuple[str, ...] = ()
    hz: float = 5.0
    width: int = 128
    height: int = 96
    fov_deg: float = 60.0
    far_m: float = 4.0
    renderer: str = "tiny"

    def __post_init__(self) -> None:
        unknown = [c for c in self.cameras if c not in CAMERA_LINKS]
        if unknown:
            raise RobotError(f"unknown camera {unknown[0]!r}; expected some of {', '.join(CAMERAS)}")
        if len(set(self.cameras)) != len(self.cameras):
            raise RobotError(f"cameras named twice: {', '.join(self.cameras)}")
        if not self.hz > 0:
            raise RobotError(f"camera rate must be positive, got {self.hz} Hz")
        if not (16 <= self.width <= 4096 and 16 <= self.height <= 4096) or self.width % 2 or self.height % 2:
            raise RobotError(f"camera size {self.width}x{self.height}: expected even numbers of pixels, 16..4096")
        if self.renderer not in RENDERERS:
            raise RobotError(f"unknown renderer {self.renderer!r}; expected one of {', '.join(RENDERERS)}")


def parse_size(text: str) -> tuple[int, int]:
    """``"WxH"`` as ``(width, height)``; RobotError otherwise."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise RobotError(f"camera size {text!r}: expected WIDTHxHEIGHT, e.g. 128x96") from None
    return w, h


def parse_cameras(text: str) -> tuple[str, ...]:
    """``"head,left_wrist"`` (or ``all``, or ``none``) as camera names; RobotError for others."""
    if text.strip() in ("", "none"):
        return ()
    if text.strip() == "all":
        return CAMERAS
    names = tuple(n.strip() for n in text.split(","))
    for n in names:
        if n not in CAMERA_LINKS:
            raise RobotError(f"unknown camera {n!r}; expected some of {', '.join(CAMERAS)} (or all)")
    return names


def _pybullet():
    with quiet_output():
        import pybullet

    return pybullet


def gpu_present() -> bool:
    """Whether a GPU render device is visible (an NVIDIA device or a DRM render node)."""
    return os.path.exists("/dev/nvidia0") or bool(glob.glob("/dev/dri/renderD*"))


def _quat_matrix(q) -> np.ndarray:
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


class SimCameras:
    """Baxter's cameras over a copy of the robot (module docstring). ``workspace`` is the
    driver's (:class:`robot.workspace.Workspace`: where the table and the garment lie). Call
    :meth:`close` at the end (or use it as a context manager)."""

    def __init__(self, config: CameraConfig, workspace) -> None:
        p = _pybullet()
        self.config = config
        self.workspace = workspace
        with quiet_stdout():
            self.client = p.connect(p.DIRECT)
        try:
            with quiet_output():  # the URDF importer's warnings are C-level output
                self.robot = baxter_mod.load(self.client)
            centre, half = workspace.table_box()
            shape = p.createVisualShape(p.GEOM_BOX, halfExtents=half.tolist(), rgbaColor=list(_TABLE_RGBA),
                                        physicsClientId=self.client)
            p.createMultiBody(0, -1, shape, basePosition=centre.tolist(), physicsClientId=self.client)
            self.renderer = self._renderer(p)
        except BaseException:
            self.close()
            raise
        self._index = {j.name: j.index for j in self.robot.joints}
        self._look_at = workspace.world_from_garment.apply(np.zeros(3))

    def _renderer(self, p) -> str:
        wanted = self.config.renderer
        if wanted == "tiny" or (wanted == "auto" and not gpu_present()):
            return "tiny"
        try:
            import pkgutil

            egl = pkgutil.get_loader("eglRenderer")
            plugin = p.loadPlugin(egl.get_filename(), "_eglRendererPlugin", physicsClientId=self.client) if egl else -1
        except Exception:  # noqa: BLE001 - any failure to load the plugin means no hardware renderer
            plugin = -1
        if plugin < 0:
            if wanted == "hardware":
                raise RobotError("the hardware renderer (pybullet's EGL plugin) did not load; use --renderer tiny")
            return "tiny"
        return "hardware"

    def close(self) -> None:
        if getattr(self, "client", None) is not None:
            try:
                _pybullet().disconnect(physicsClientId=self.client)
            finally:
                self.client = None

    def __enter__(self) -> SimCameras:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _set(self, state: RobotState) -> None:
        p = _pybullet()
        for name, q in zip(state.joint_names, state.joint_positions):
            index = self._index.get(name)
            if index is not None:
                p.resetJointState(self.robot.body, index, float(q), physicsClientId=self.client)

    def _link_pose(self, link: int) -> tuple[np.ndarray, np.ndarray]:
        s = _pybullet().getLinkState(self.robot.body, link, computeForwardKinematics=True, physicsClientId=self.client)
        return np.array(s[4]), np.array(s[5])

    def poses(self, state: RobotState) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """World poses ``(position (3,) m, quaternion (4,) x y z w)`` at ``state`` of the
        fingertips (``left_gripper``, ``right_gripper``) and of every camera link (by its
        Baxter link name)."""
        self._set(state)
        names = [f"{arm}_gripper" for arm in ARMS] + list(CAMERA_LINKS.values())
        return {n: self._link_pose(self.robot.links[n]) for n in names}

    def view(self, camera: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where ``camera`` is now (after :meth:`poses` or :meth:`render`): eye, target and up (world)."""
        eye, q = self._link_pose(self.robot.links[CAMERA_LINKS[camera]])
        rot = _quat_matrix(q)
        if camera == "head":
            forward = self._look_at - eye
            forward /= np.linalg.norm(forward)
            side = np.cross(forward, [0.0, 0.0, 1.0])
            up = np.cross(side, forward)
            return eye, self._look_at, up / np.linalg.norm(up)
        return eye, eye + rot[:, 2], -rot[:, 1]

    def render(self, state: RobotState, cameras: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
        """Each camera's picture at ``state`` (default: every configured one), (H, W, 3) uint8 RGB."""
        p = _pybullet()
        c, cfg = self.client, self.config
        self._set(state)
        bodies = []
        v, tri = np.asarray(state.cloth_vertices, dtype=float), np.asarray(state.cloth_triangles, dtype=np.int64)
        try:
            if len(v) and len(tri):
                v = v + np.array([0.0, 0.0, LIFT])
                normal_z = np.cross(v[tri[:, 1]] - v[tri[:, 0]], v[tri[:, 2]] - v[tri[:, 0]])[:, 2]
                for faces, colour in ((tri[normal_z >= 0], FACE_UP), (tri[normal_z < 0], FACE_DOWN)):
                    if len(faces):
                        indices = np.concatenate([faces, faces[:, ::-1]]).ravel().tolist()
                        shape = p.createVisualShape(p.GEOM_MESH, vertices=v.tolist(), indices=indices,
                                                    rgbaColor=list(colour), physicsClientId=c)
                        bodies.append(p.createMultiBody(0, -1, shape, physicsClientId=c))
            renderer = p.ER_BULLET_HARDWARE_OPENGL if self.renderer == "hardware" else p.ER_TINY_RENDERER
            out = {}
            for camera in cfg.cameras if cameras is None else cameras:
                proj = p.computeProjectionMatrixFOV(fov=cfg.fov_deg, aspect=cfg.width / cfg.height,
                                                    nearVal=NEAR_M[camera], farVal=cfg.far_m, physicsClientId=c)
                eye, target, up = self.view(camera)
                view = p.computeViewMatrix(eye.tolist(), target.tolist(), up.tolist(), physicsClientId=c)
                _, _, rgba, _, _ = p.getCameraImage(cfg.width, cfg.height, view, proj, renderer=renderer,
                                                    lightDirection=[0.3, 0.2, 1.0], shadow=0, physicsClientId=c)
                out[camera] = np.asarray(rgba, dtype=np.uint8).reshape(cfg.height, cfg.width, 4)[:, :, :3].copy()
        finally:
            for body in bodies:
                p.removeBody(body, physicsClientId=c)
        return out


def horizontal_fov_deg(config: CameraConfig) -> float:
    """The horizontal field of view of ``config``'s pictures, degrees."""
    return math.degrees(2 * math.atan(math.tan(math.radians(config.fov_deg) / 2) * config.width / config.height))
