"""Render one episode to PNG frames and an animated GIF (top-down plan of the building).

    python examples/render_episode.py [--out runs/frames] [--seed 0] [--smoke]

``render_mode="rgb_array"`` returns an (H, W, 3) uint8 picture of the scan's plan with each
agent's trajectory, the reference path and the goal; ``render_mode="ansi"`` a text summary.
Needs the ``render`` extra (matplotlib; Pillow comes with it).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from PIL import Image

import coopvln_env


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="runs/frames", help="folder for frame_000.png ... and episode.gif")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--smoke", action="store_true", help="tiny sizes (a test runs this)")
    args = p.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    env = coopvln_env.parallel_env(budget=3, render_mode="rgb_array", message_source="observation")
    observations, infos = env.reset(seed=args.seed)
    frames = [env.render()]
    while env.agents:
        # The oracle (privileged, for demos and imitation) walks every agent to its goal.
        actions = {a: {"move": env.oracle.teacher_action(a), "send": 1} for a in env.agents}
        observations, rewards, terminations, truncations, infos = env.step(actions)
        frames.append(env.render())
    for i, frame in enumerate(frames):
        Image.fromarray(frame).save(out / f"frame_{i:03d}.png")
    images = [Image.fromarray(f) for f in frames]
    images[0].save(out / "episode.gif", save_all=True, append_images=images[1:], duration=600, loop=0)
    env.close()
    print(
        json.dumps(
            {
                "frames": len(frames),
                "shape": list(np.asarray(frames[0]).shape),
                "gif": str(out / "episode.gif"),
            }
        )
    )


if __name__ == "__main__":
    main()
