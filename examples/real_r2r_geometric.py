"""Real Matterport graphs and R2R instructions, with geometric features (no images needed).

    python examples/real_r2r_geometric.py --connectivity DIR --r2r DIR [--split val_unseen] [--smoke]

DIR for ``--connectivity`` holds ``{scan}_connectivity.json`` (the Matterport3D simulator's
``connectivity/`` folder, 90 scans, 61 of them in R2R train); DIR for ``--r2r`` holds
``R2R_{train,val_seen,val_unseen}.json`` (the R2R release). Neither needs the Matterport
licence. ``features="geometric"`` builds per-view features from the graph alone (view angles
and the neighbours seen in each view), so the whole task runs without the licensed images;
with them, pass ``features="path/to/ResNet-152-imagenet.tsv"`` (EnvDrop TSV) or a HAMT/DUET
``.hdf5`` file instead.

Without ``--connectivity``/``--r2r`` the script points at the embedded procedural world's
files, which are written in exactly these formats, so it runs offline. The ``COOPVLN_DATA``
environment variable may name a folder holding ``matterport/connectivity`` and ``r2r``.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

import coopvln_env


def data_dirs(args) -> tuple[str, str, str]:
    """The folders to read, and where they came from."""
    if args.connectivity and args.r2r:
        return args.connectivity, args.r2r, "given"
    from coopvln_env.data.locations import DATA_ENV, real_data_dirs

    found = real_data_dirs()
    if found is not None:
        return str(found[0]), str(found[1]), DATA_ENV
    from coopvln_env.procedural import ProceduralConfig, ensure_procedural_world

    root = ensure_procedural_world(ProceduralConfig())
    return str(root / "connectivity"), str(root / "r2r"), "procedural world files"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--connectivity", metavar="DIR")
    p.add_argument("--r2r", metavar="DIR")
    p.add_argument("--split", default="val_unseen")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--smoke", action="store_true", help="tiny sizes (a test runs this)")
    args = p.parse_args()
    connectivity, r2r, source = data_dirs(args)

    env = coopvln_env.parallel_env(
        world="r2r",
        connectivity_dir=connectivity,
        r2r_dir=r2r,
        split=args.split,
        features="geometric",
        budget=3,
    )
    rng = np.random.default_rng(0)
    episodes = 3 if args.smoke else args.episodes
    lengths = []
    for episode in range(episodes):
        observations, infos = env.reset(seed=episode)
        steps = 0
        while env.agents:
            actions = {}
            for agent in env.agents:
                legal = np.flatnonzero(observations[agent]["move_mask"])
                action = {"move": int(rng.choice(legal)), "send": 0}
                if "message" in env.action_space(agent).spaces:
                    action["message"] = np.zeros(env.action_space(agent)["message"].shape, np.float32)
                actions[agent] = action
            observations, rewards, terminations, truncations, infos = env.step(actions)
            steps += 1
        lengths.append(steps)
    obs_shapes = {k: list(v.shape) for k, v in env.observation_space("agent_0").spaces.items()}
    print(
        json.dumps(
            {
                "source": source,
                "split": args.split,
                "episodes": episodes,
                "mean_steps": float(np.mean(lengths)),
                "observation": obs_shapes,
            }
        )
    )


if __name__ == "__main__":
    main()
