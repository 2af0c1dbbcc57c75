"""Train a discrete message channel (``message_source="token"``) with MaskablePPO; show the words matter.

A speaker-listener task, as MPE's ``simple_speaker_listener``, on a hand-built "fork" world
written in the real Matterport/R2R file formats: the hall's start leads to a junction with B
corridors (two viewpoints each, 3.5 m apart, so only a corridor's far end is within the 3 m
success radius). Each episode's reference path walks to the junction and down one corridor, and
its instruction names that corridor by colour ("walk down the hall and take the red corridor ...").
With ``instruction_access="leader"`` only agent_0 (the speaker, at the hall's start) reads it;
agent_1 (the listener) starts at the junction, where every episode looks the same to it, and
must learn what agent_0's token means. One talk round (``talk_rounds=1``) lets the token arrive
before agent_1's first move; a budget of 1 allows one token per agent and episode.

One MaskablePPO policy is shared by both agents (sb3-contrib, through the batched SB3 VecEnv
``coopvln_env.integrations.sb3.make_batched_vec_env``): each agent slot's action is
``MultiDiscrete([2(K+1), V])``, ``[2*move + send, token]``, with the concatenated masks; the
received token is one-hot in the flat observation. Two small additions make the task learnable
in minutes, both stock SB3 practice: a features extractor that embeds the instruction's token
ids as a bag of words (the flat view divides ids by the vocabulary size, which an MLP reads
poorly), and, as in MPE's speaker-listener, the speaker is also rewarded with the listener's
reward (the env's rewards are per agent: without it nothing rewards agent_0's choice of token).
Rewards are sparse: 1 at a successful STOP, nothing else.

The trained policy is then evaluated on the split's episodes (in order, the same for each run)
three ways: with its own tokens (``real``), with each sent token replaced by one the policy sent
in another episode of the real run (``shuffled``: tokens shuffled across episodes), and with
uniformly random ids (``random``). If the listener learned to use the channel, agent_1's success
rate is lower in the last two. Only the ids are replaced: when a speaker also uses silence (not
sending) as a word, that word survives both, so they can stay above chance (``transmissions``,
per agent and episode, shows how often each agent spoke).

    pip install "coopvln[sb3]"
    python examples/token_channel.py [--smoke] [--iterations 200] [--num-envs 64]

Prints one JSON line: iterations, env_steps (agent-slot steps), illegal_moves, seconds_per_iteration
(collection and update), env_steps_per_second (collection only), and per evaluation the success
rate, mean return (the env's own) and transmissions of each agent.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from coopvln_env import load_world
from coopvln_env.integrations.gym_vector import CoopVLNVectorEnv

COLOURS = ("red", "green", "blue", "yellow", "purple", "orange")
TEMPLATES = (
    "walk down the hall and take the {} corridor to its end .",
    "go down the hall then take the {} corridor and stop at the end .",
    "move down the hall and follow the {} corridor to the end .",
    "walk along the hall and enter the {} corridor , stop at its end .",
    "head down the hall and take the {} corridor all the way .",
)
"""Five phrasings per corridor (the vocabulary keeps only words seen at least five times)."""
SPACING_M = 3.5
SCAN = "fork"


def write_fork_world(root: Path, branches: int, dim: int = 8, seed: int = 0) -> tuple[Path, Path, Path]:
    """Write the fork world's connectivity, R2R train split and per-view features under ``root``.

    Viewpoint 0 is the hall's start, 1 the junction; corridor b is viewpoints 2 + 2b (near) and
    3 + 2b (its end, the goal), at headings spread over [-90, 90] degrees. Episode b walks
    0, 1, 2 + 2b, 3 + 2b, so agent_1 (at ``floor(3 / 2) = 1`` of the path) starts at the junction.
    """
    angles = np.linspace(-90.0, 90.0, branches)
    positions = [(0.0, 0.0), (0.0, SPACING_M)]  # the hall's start and the junction
    edges = [(0, 1)]
    for a in np.radians(angles):
        d = np.array([math.sin(a), math.cos(a)])  # heading 0 faces +y, clockwise positive
        first = len(positions)
        positions += [tuple(positions[1] + SPACING_M * d), tuple(positions[1] + 2 * SPACING_M * d)]
        edges += [(1, first), (first, first + 1)]
    n = len(positions)
    linked = [[False] * n for _ in range(n)]
    for i, j in edges:
        linked[i][j] = linked[j][i] = True
    nodes = [
        {
            "image_id": f"vp{i}",
            "pose": [1, 0, 0, x, 0, 1, 0, y, 0, 0, 1, 1.5, 0, 0, 0, 1],
            "included": True,
            "unobstructed": linked[i],
            "visible": linked[i],
            "height": 1.5,
        }
        for i, (x, y) in enumerate(positions)
    ]
    conn, r2r = root / "connectivity", root / "r2r"
    conn.mkdir(parents=True, exist_ok=True)
    r2r.mkdir(parents=True, exist_ok=True)
    (conn / f"{SCAN}_connectivity.json").write_text(json.dumps(nodes))
    items = [
        {
            "distance": 3 * SPACING_M,
            "scan": SCAN,
            "path_id": b,
            "path": ["vp0", "vp1", f"vp{2 + 2 * b}", f"vp{3 + 2 * b}"],
            "heading": 0.0,
            "instructions": [t.format(COLOURS[b]) for t in TEMPLATES],
        }
        for b in range(branches)
    ]
    (r2r / "R2R_train.json").write_text(json.dumps(items))
    rng = np.random.default_rng(seed)
    features = root / "features.npz"
    np.savez(
        features,
        keys=np.array([f"{SCAN}_vp{i}" for i in range(n)]),
        features=rng.standard_normal((n, 36, dim)).astype(np.float32),
    )
    return conn, r2r, features


def evaluate(model, world, env_options: dict, mode: str, episodes: int, pool=None, seed: int = 0):
    """Run the trained policy on ``episodes`` episodes (the split in order, paired across modes).

    ``mode`` is ``"real"`` (the policy's own tokens), ``"shuffled"`` (each sent token replaced by
    one the same agent sent in another episode of the real run, which may name the same corridor:
    ``pool`` maps (agent, episode index) to those) or ``"random"`` (uniform ids). Returns the
    per-agent success rate and mean return, and, for ``"real"``, the pool of sent tokens.
    """
    num_envs = min(64, episodes)
    env = CoopVLNVectorEnv(
        num_envs, world_obj=world, seed=seed, **{**env_options, "episode_order": "sequential"}
    )
    rng = np.random.default_rng(seed)
    n = env.num_agents
    vocab = env.layout.vocab_size
    obs, mask = env.reset_arrays(seed=seed)
    sent: dict[tuple[int, int], list[int]] = {}
    finished = 0
    while finished < episodes:
        actions, _ = model.predict(obs, action_masks=mask, deterministic=True)
        actions = np.asarray(actions).reshape(num_envs * n, -1).copy()
        episode = np.repeat(np.asarray(env.core.episode_index), n)
        sends = (actions[:, 0] % 2 == 1) & mask[np.arange(num_envs * n), actions[:, 0]]
        for slot in np.flatnonzero(sends):
            agent, ep = slot % n, int(episode[slot])
            if mode == "real":
                sent.setdefault((agent, ep), []).append(int(actions[slot, 1]))
            elif mode == "shuffled":
                others = [t for (a, e), tokens in pool.items() if a == agent and e != ep for t in tokens]
                actions[slot, 1] = others[rng.integers(len(others))] if others else rng.integers(vocab)
            else:
                actions[slot, 1] = rng.integers(vocab)
        step = env.step_arrays(actions)
        obs, mask = step.observation, step.action_mask
        finished += int((~step.infos["active"].reshape(num_envs, n).any(1)).sum())
    records = env.recorder.pop_arrays()
    out = {
        "success_rate": [round(float(x), 3) for x in records["success"][:episodes].mean(0)],
        "return": [round(float(x), 3) for x in records["returns"][:episodes].mean(0)],
        "transmissions": [round(float(x), 3) for x in records["transmissions"][:episodes].mean(0)],
    }
    return out, sent


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--smoke", action="store_true", help="2 tiny iterations (a test runs this)")
    p.add_argument("--iterations", type=int, default=200, help="PPO updates")
    p.add_argument("--num-envs", type=int, default=64, help="episodes stepped together (x 2 agent slots)")
    p.add_argument("--n-steps", type=int, default=16, help="steps per agent slot per iteration")
    p.add_argument("--branches", type=int, default=3, help=f"corridors at the junction (2..{len(COLOURS)})")
    p.add_argument("--vocab-size", type=int, default=3, help="V, the token ids")
    p.add_argument("--ent-coef", type=float, default=0.05, help="PPO's entropy bonus")
    p.add_argument("--eval-episodes", type=int, default=600)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    if args.smoke:
        args.iterations, args.num_envs, args.n_steps, args.eval_episodes = 2, 4, 8, 12
    if not 2 <= args.branches <= len(COLOURS):
        p.error(f"--branches must lie in [2, {len(COLOURS)}]")

    import torch

    from coopvln_env.core import RewardConfig

    torch.set_num_threads(1)  # small MLPs: torch's thread pool only slows them on a shared host
    torch.manual_seed(args.seed)
    env_options = dict(
        instruction_access="leader",
        message_source="token",
        vocab_size=args.vocab_size,
        message_tokens=1,
        talk_rounds=1,
        budget=1,
        max_steps=5,
        max_candidates=args.branches + 1,
        rewards=RewardConfig(progress=0.0, success=1.0, failure=0.0),
    )
    with tempfile.TemporaryDirectory() as tmp:
        conn, r2r, features = write_fork_world(Path(tmp), args.branches, seed=args.seed)
        world = load_world("r2r", connectivity_dir=conn, r2r_dir=r2r, features=features)
        summary = train_and_evaluate(args, world, env_options)
    print(json.dumps(summary))


def train_and_evaluate(args, world, env_options: dict) -> dict:
    """Train MaskablePPO on the fork world, evaluate it three ways; the summary of :func:`main`."""
    import torch
    from sb3_contrib import MaskablePPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
    from stable_baselines3.common.vec_env import VecEnvWrapper

    from coopvln_env.integrations.sb3 import make_batched_vec_env

    class InstructionBag(BaseFeaturesExtractor):
        """The flat observation with its instruction ids (``scale`` times the stored value)
        replaced by the sum of their learned embeddings; ``<PAD>`` (id 0) adds nothing."""

        def __init__(self, observation_space, start: int, stop: int, scale: float, vocab: int, dim: int = 16):
            super().__init__(
                observation_space, features_dim=observation_space.shape[0] - (stop - start) + dim
            )
            self.span, self.scale, self.vocab = (start, stop), scale, vocab
            self.embed = torch.nn.EmbeddingBag(vocab, dim, mode="sum", padding_idx=0)

        def forward(self, obs):
            a, b = self.span
            ids = torch.round(obs[:, a:b] * self.scale).long().clamp(0, self.vocab - 1)
            return torch.cat([obs[:, :a], obs[:, b:], self.embed(ids)], dim=1)

    class SpeakerReward(VecEnvWrapper):
        """agent_0's slot also earns its partners' rewards while it is active (MPE's speaker is
        rewarded with the listener's reward); the listener keeps its own. The episode records
        (``recorder``) keep the env's own per-agent returns."""

        def reset(self):
            return self.venv.reset()

        def step_async(self, actions) -> None:
            self._speaking = self.venv.venv.core.active.reshape(-1, self.venv.venv.num_agents)[:, 0].copy()
            self.venv.step_async(actions)

        def step_wait(self):
            obs, rewards, dones, infos = self.venv.step_wait()
            r = rewards.reshape(len(self._speaking), -1).copy()
            r[:, 0] += r[:, 1:].sum(axis=1) * self._speaking
            return obs, r.reshape(-1).astype(np.float32), dones, infos

        def action_masks(self):
            return self.venv.action_masks()

    class CollectionTimer(BaseCallback):
        """Seconds spent collecting rollouts (the env and the policy's forward pass), and rollouts."""

        def __init__(self):
            super().__init__()
            self.seconds, self.rollouts, self._t = 0.0, 0, 0.0

        def _on_step(self) -> bool:
            return True

        def _on_rollout_start(self) -> None:
            self._t = time.perf_counter()

        def _on_rollout_end(self) -> None:
            self.seconds += time.perf_counter() - self._t
            self.rollouts += 1

    base = make_batched_vec_env(args.num_envs, seed=args.seed, world_obj=world, **env_options)
    venv = SpeakerReward(base)
    _, start, stop, scale, _ = next(f for f in base.venv.layout.fields if f[0] == "instruction")
    model = MaskablePPO(
        "MlpPolicy",
        venv,
        n_steps=args.n_steps,
        batch_size=min(512, args.n_steps * venv.num_envs),
        n_epochs=4,
        ent_coef=args.ent_coef,
        seed=args.seed,
        verbose=0,
        policy_kwargs=dict(
            features_extractor_class=InstructionBag,
            features_extractor_kwargs=dict(start=start, stop=stop, scale=scale, vocab=len(world.vocab)),
        ),
    )
    timer = CollectionTimer()
    t0 = time.perf_counter()
    model.learn(total_timesteps=args.iterations * args.n_steps * venv.num_envs, callback=timer)
    seconds = time.perf_counter() - t0
    trained = base.venv.recorder.pop_arrays()
    last = trained["success"][-min(len(trained["success"]), 4 * args.num_envs) :]
    episodes = args.eval_episodes
    real, pool = evaluate(model, world, env_options, "real", episodes, seed=args.seed + 1)
    shuffled, _ = evaluate(model, world, env_options, "shuffled", episodes, pool=pool, seed=args.seed + 1)
    random_ids, _ = evaluate(model, world, env_options, "random", episodes, seed=args.seed + 1)
    return {
        "example": "token_channel",
        "algorithm": "MaskablePPO",
        "iterations": timer.rollouts,
        "env_steps": int(model.num_timesteps),
        "illegal_moves": int(base.illegal_moves),
        "seconds_per_iteration": round(seconds / max(timer.rollouts, 1), 3),
        "env_steps_per_second": round(model.num_timesteps / max(timer.seconds, 1e-9), 1),
        "train_seconds": round(seconds, 1),
        "branches": args.branches,
        "vocab_size": args.vocab_size,
        "chance_success_rate": round(1.0 / args.branches, 3),
        "train_success_rate_last": [round(float(x), 3) for x in last.mean(0)] if len(last) else None,
        "eval_episodes": episodes,
        "real": real,
        "shuffled": shuffled,
        "random": random_ids,
        "listener_sr_real_minus_shuffled": round(real["success_rate"][1] - shuffled["success_rate"][1], 3),
    }


if __name__ == "__main__":
    main()
