"""What a rendered frame costs, by shadow-map size: the choice behind ``render.SHADOW_MAP_PX``.

python docs/experiments/render_cost.py 40
renders the default design's pair at primitive III's start (the front robot pitched up against
the step, where a coarse shadow map stripes the tilted shells) N times at a study trial's video
size (480 x 272) and at ``roach-design render``'s (640 x 360), once with MuJoCo's default
shadow map (4096 px) and once at each smaller size, alternating so that a busy machine slows
all alike; it prints the milliseconds a frame and how far each frame is from the 4096-px
frame of the same state (pixel values 0-255).
"""

from __future__ import annotations

import sys
import time

import numpy as np

from roach_design.core.design import Design
from roach_design.evaluation.render import EpisodeRenderer
from roach_design.sim.env import ClimbEnv
from roach_design.sim.tasks import env_config_for

SIZES_PX = (4096, 2048, 1024)


def main(frames: int) -> None:
    env = ClimbEnv(Design(), env_config_for("III"))
    env.reset(seed=0)
    for width, height in ((480, 272), (640, 360)):
        times = {s: [] for s in SIZES_PX}
        images = {}
        for _ in range(frames):
            for size in SIZES_PX:
                rend = EpisodeRenderer(env, width, height, shadow_map_px=size)
                rend.frame("warm-up")
                t = time.perf_counter()
                images[size] = rend.frame("cost")
                times[size].append(time.perf_counter() - t)
                rend.close()
        ref = images[SIZES_PX[0]].astype(int)
        print(f"{width} x {height}, {frames} frames each")
        for size in SIZES_PX:
            diff = np.abs(images[size].astype(int) - ref)
            print(f"  shadow map {size:>4} px: {1e3 * np.median(times[size]):6.1f} ms a frame (median);"
                  f" against 4096 px: {np.mean(diff.max(axis=2) > 8):.2%} of pixels differ by more than 8,"
                  f" mean difference {diff.mean():.2f}, largest {diff.max()}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 40)
