"""Offscreen renders of episodes: a camera that follows the pair, connections made visible.

Magnets are drawn dim when off and bright yellow when engaged, the tether only while it
is clipped on, and the outcome state and time are written in the top-left corner.
Needs an offscreen OpenGL: EGL (default) or OSMesa (``MUJOCO_GL=osmesa``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image, ImageDraw  # noqa: E402

from mjcf_builder.runtime import BACK, FRONT  # noqa: E402
from roach_design.core.design import Design  # noqa: E402
from roach_design.core.errors import OptionError  # noqa: E402
from roach_design.sim.env import ClimbEnv, EnvConfig  # noqa: E402

ENGAGED_RGBA = np.array([1.0, 0.9, 0.1, 1.0])
FORMATS = (".mp4", ".gif", ".png")
# MuJoCo's default shadow map is 4096 px a side. For frames of 480-640 px, 2048 gives the same
# picture (0.05% of pixels differ by more than 8 of 255) at 75-78% of the frame time through
# EGL's software renderer; 1024 stripes the tilted shells with shadow acne
# (docs/experiments/render_cost.py).
SHADOW_MAP_PX = 2048


class EpisodeRenderer:
    def __init__(self, env: ClimbEnv, width: int = 640, height: int = 360,
                 shadow_map_px: int = SHADOW_MAP_PX) -> None:
        self.env, self.width, self.height = env, width, height
        m = env.model
        m.vis.global_.offwidth = max(m.vis.global_.offwidth, width)
        m.vis.global_.offheight = max(m.vis.global_.offheight, height)
        m.vis.quality.shadowsize = shadow_map_px  # read when the renderer's GL context is made
        self.renderer = mujoco.Renderer(m, height, width)
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.camera.distance, self.camera.azimuth, self.camera.elevation = 0.55, -62.0, -18.0
        self._magnet_rgba = {g: m.geom_rgba[g].copy() for looks in env.ix.magnet_looks for g in looks}
        self._tether_rgba = m.tendon_rgba[env.ix.tether_tendon].copy()

    def frame(self, caption: str) -> np.ndarray:
        env, m, d = self.env, self.env.model, self.env.data
        for k, looks in enumerate(env.ix.magnet_looks):
            on = bool(env._magnets_on[k])
            for g in looks:
                m.geom_rgba[g] = ENGAGED_RGBA if on else self._magnet_rgba[g] * [0.6, 0.6, 0.6, 1.0]
        m.tendon_rgba[env.ix.tether_tendon] = self._tether_rgba if env.ix.tether_attached() else [0, 0, 0, 0]
        mid = 0.5 * (d.xpos[env.ix.robots[FRONT].body] + d.xpos[env.ix.robots[BACK].body])
        self.camera.lookat[:] = [mid[0], mid[1], max(0.03, mid[2])]
        self.renderer.update_scene(d, self.camera)
        img = Image.fromarray(self.renderer.render())
        draw = ImageDraw.Draw(img)
        draw.rectangle([6, 6, 8 + 7 * len(caption), 24], fill=(0, 0, 0))
        draw.text((10, 9), caption, fill=(255, 255, 255))
        return np.asarray(img)

    def close(self) -> None:
        self.renderer.close()


def render_episode(design: Design, actor: Any, config: Any, seed: int, out: str | Path, width: int = 640,
                   height: int = 360, max_frames: int | None = None) -> dict[str, Any]:
    """Run one episode and write it as MP4, GIF (every frame) or PNG (the last frame)."""
    out = Path(out)
    if out.suffix.lower() not in FORMATS:
        raise OptionError("--out", str(out), f"a file ending in {', '.join(FORMATS)}")
    env = ClimbEnv(design, config)
    obs, info = env.reset(seed=seed)
    actor.start_path(seed)
    rend = EpisodeRenderer(env, width, height)
    frames = [rend.frame(f"{info['outcome']}  t = 0.0 s")]
    done = False
    while not done and (max_frames is None or len(frames) < max_frames):
        obs, r, term, trunc, info = env.step(actor.act(obs))
        done = term or trunc
        frames.append(rend.frame(f"{info['outcome']}  t = {info.get('time_s', 0):.1f} s"))
    rend.close()
    out.parent.mkdir(parents=True, exist_ok=True)
    suffix = out.suffix.lower()
    if suffix == ".png":
        Image.fromarray(frames[-1]).save(out)
    elif suffix == ".gif":
        imgs = [Image.fromarray(f) for f in frames]
        imgs[0].save(out, save_all=True, append_images=imgs[1:], duration=100, loop=0)
    else:
        import imageio.v2 as imageio

        with imageio.get_writer(out, fps=10, codec="libx264", quality=7, macro_block_size=8) as w:
            for f in frames:
                w.append_data(f)
    return {"frames": len(frames), "outcome": info["outcome"], "path": str(out)}


def render_design_png(design: Design, out: str | Path, config: Any = None, seed: int = 0) -> Path:
    """A still of the design at primitive II's start: both robots, magnets, step, channel."""
    env = ClimbEnv(design, config or EnvConfig(start="II"))
    env.reset(seed=seed)
    rend = EpisodeRenderer(env)
    img = rend.frame(f"design {design.digest()}")
    rend.close()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(img).save(out)
    return out
