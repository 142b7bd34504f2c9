"""The simulated cameras' cost (robot/camera.py): wall time per image per camera and size, with
the JPEG encoding the robot data adds, against a raw ceiling: pybullet's renderer drawing the
same picture of an empty world (no Baxter, no table, no cloth). Note the machine's load with it.

    python bench/cameras.py                     # 64x48, 128x96, 256x192, 640x480; 10 shots each
    python bench/cameras.py --sizes 128x96 --shots 30 --renderer auto

The robot stands at rest over the towel (SimConfig's default cloth); the left arm first reaches
over the cloth so its wrist camera looks at it.
"""

from __future__ import annotations

import argparse
import os
import time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="64x48,128x96,256x192,640x480")
    parser.add_argument("--shots", type=int, default=10)
    parser.add_argument("--renderer", default="tiny", choices=("tiny", "hardware", "auto"))
    args = parser.parse_args()

    import numpy as np

    from teleop_aog.replay.robot_data import jpeg
    from teleop_aog.robot.camera import CAMERAS, CameraConfig, SimCameras, _pybullet, parse_size
    from teleop_aog.robot.driver import CartesianPath
    from teleop_aog.robot.sim import PybulletBaxter, SimConfig

    p = _pybullet()
    print("load average %.2f %.2f %.2f" % os.getloadavg())
    with PybulletBaxter(SimConfig(garment="towel")) as driver:
        over = driver.workspace.world_from_garment.apply(np.array([[0.0, 0.1, 0.15]]))
        driver.move({"left": CartesianPath(over)})
        state = driver.state(links=False)
        print(f"cloth: {len(state.cloth_vertices)} nodes, {len(state.cloth_triangles)} triangles")
        print(f"{'size':>9} {'camera':>12} {'render ms':>10} {'jpeg ms':>8} {'ceiling ms':>11} {'ratio':>6} {'jpeg kB':>8}")
        for text in args.sizes.split(","):
            w, h = parse_size(text)
            config = CameraConfig(cameras=CAMERAS, width=w, height=h, renderer=args.renderer)
            with SimCameras(config, driver.workspace) as cams:
                empty = p.connect(p.DIRECT)
                view = p.computeViewMatrix([0, 0, 1], [0, 0, 0], [0, 1, 0], physicsClientId=empty)
                proj = p.computeProjectionMatrixFOV(60, w / h, 0.02, 4.0, physicsClientId=empty)
                t0 = time.perf_counter()
                for _ in range(args.shots):
                    p.getCameraImage(w, h, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=empty)
                ceiling = (time.perf_counter() - t0) / args.shots
                p.disconnect(physicsClientId=empty)
                for camera in CAMERAS:
                    cams.render(state, (camera,))  # warm
                    t0 = time.perf_counter()
                    for _ in range(args.shots):
                        image = cams.render(state, (camera,))[camera]
                    render = (time.perf_counter() - t0) / args.shots
                    t0 = time.perf_counter()
                    for _ in range(args.shots):
                        data = jpeg(image)
                    enc = (time.perf_counter() - t0) / args.shots
                    print(f"{text:>9} {camera:>12} {1000 * render:>10.1f} {1000 * enc:>8.2f} {1000 * ceiling:>11.1f} "
                          f"{render / ceiling:>6.1f} {len(data) / 1000:>8.1f}  ({cams.renderer})")
    print("load average %.2f %.2f %.2f" % os.getloadavg())


if __name__ == "__main__":
    main()
