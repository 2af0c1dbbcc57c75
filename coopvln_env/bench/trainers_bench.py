"""``coopvln bench trainers``: collection speed of each installed trainer, batched against one episode.

For each trainer library that is installed, each row times the collection of random *legal*
actions (sampled from the env's own masks, as a masked policy would) through two paths at the
same E, side by side in one run on the same world:

- **batched**: the adapter over the vectorized core (TorchRL: ``CoopVLNTorchEnv.rollout``, the
  path BenchMARL uses too; SB3: ``CoopVLNVecEnv.step``; RLlib: ``CoopVLNVectorMultiAgentEnv``,
  through ``MultiAgentEnvRunner.sample`` (row ``rllib``) and its ``step`` alone (``rllib-env``));
- **one episode**: the adapter over the ParallelEnv, one episode per env object (TorchRL:
  ``PettingZooWrapper`` envs in a ``SerialEnv``, as BenchMARL vectorises a non-batched task; SB3:
  SuperSuit's ``concat_vec_envs_v1``; RLlib: its ``SyncVectorMultiAgentEnv`` of
  ``CoopVLNMultiAgentEnv`` copies). These step their E episodes one after the other, so their
  rate does not grow with E; past ``ONE_EPISODE_MAX_COPIES`` copies the row measures that many
  (the ``one_episode_copies`` column) instead of building a thousand ParallelEnvs.

With ``--device`` a ``torchrl-device`` row adds the batched TorchRL env over the device-resident
torch core on that device (E = 65,536 on CUDA), in indices mode, batched path only.

``env_steps_per_second`` counts episode-steps (one step of one episode, all its agents);
``agent_steps_per_second`` is that times N. ``ratio`` is batched / one episode. Wall-clock time
(a trainer waits on wall-clock); run it on a quiet host, the ratio is what carries over.

Trainer libraries and torch are imported inside the functions that time them, so importing this
module imports neither.
"""

from __future__ import annotations

import importlib.util
import logging
import time
import warnings

import numpy as np

from coopvln_env.bench.env_bench import DEVICE_BATCH
from coopvln_env.errors import ConfigError

logger = logging.getLogger(__name__)

BATCHES = (1, 64, 1024)
ONE_EPISODE_MAX_COPIES = 64
TRAINERS = ("torchrl", "sb3", "rllib")
END_KEYS = tuple(
    key for name in ("reward", "done", "terminated", "truncated") for key in (name, ("agents", name))
)
MODULES = {
    "torchrl": ("torchrl", "tensordict"),
    "sb3": ("stable_baselines3", "supersuit"),
    "rllib": ("ray.rllib", "torch"),
}


def installed(trainer: str) -> bool:
    """Whether the packages a trainer's two paths need are importable."""
    try:
        return all(importlib.util.find_spec(m) is not None for m in MODULES[trainer])
    except ModuleNotFoundError:  # a dotted name whose parent package (ray) is absent
        return False


def _timed(step, min_seconds: float, min_calls: int) -> tuple[int, float]:
    """Call ``step()`` (which returns the episode-steps it did) until both minimums are met."""
    done, calls, t0 = 0, 0, time.perf_counter()
    while True:
        done += step()
        calls += 1
        elapsed = time.perf_counter() - t0
        if calls >= min_calls and elapsed >= min_seconds:
            return done, elapsed


def _masked_sample_torch(mask, generator):
    """One uniformly random legal action per row of a bool mask (Gumbel-max over the legal ones)."""
    import torch

    noise = torch.rand(mask.shape, generator=generator, device=mask.device)
    return torch.where(mask, noise, -1.0).argmax(-1)


def _random_policy(group: str, generator):
    """A TorchRL policy of random legal actions for ``group`` (one argument: TorchRL reads the names)."""

    def policy(tensordict):
        mask = tensordict.get((group, "action_mask"))
        tensordict.set((group, "action"), _masked_sample_torch(mask, generator))
        return tensordict

    return policy


def torchrl_rows(batches, options: dict, min_seconds: float, rollout_len: int) -> list[dict]:
    import torch
    from torchrl.envs import SerialEnv

    from coopvln_env.integrations.torchrl import make_env as one_episode_env
    from coopvln_env.integrations.torchrl_batched import make_env

    gen = torch.Generator().manual_seed(0)
    rows = []
    for e in batches:
        env = make_env(e, seed=0, **options)

        policy = _random_policy("agents", gen)

        state = {"td": env.reset()}

        def batched_step(env=env, policy=policy, state=state, e=e):
            td = env.rollout(
                rollout_len, policy, break_when_any_done=False, auto_reset=False, tensordict=state["td"]
            )
            state["td"] = env.maybe_reset(td[..., -1]["next"]).exclude(*END_KEYS)  # carry on
            return rollout_len * e

        steps, secs = _timed(batched_step, min_seconds, 2)
        batched = steps / secs
        env.close()

        copies = min(e, ONE_EPISODE_MAX_COPIES)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            single = SerialEnv(copies, lambda: one_episode_env(seed=0, **options))
            single.reset()

            one_policy = _random_policy("agent", gen)

            def one_step(single=single, copies=copies, one_policy=one_policy):
                single.rollout(rollout_len, one_policy, break_when_any_done=False)
                return rollout_len * copies

            steps, secs = _timed(one_step, min_seconds, 1)
            single.close()
        rows.append(_row("torchrl", e, batched, steps / secs, copies, env.n_agents))
        logger.info("torchrl E=%d: %.0f vs %.0f env-steps/s", e, batched, steps / secs)
    return rows


def torchrl_device_row(device: str, e: int, options: dict, min_seconds: float, rollout_len: int) -> dict:
    """The batched TorchRL env over the device-resident torch core (``TorchVectorCoopVLN``) on
    ``device``, with the random legal policy on the same device: the row of issue 20's GPU target
    (E = 65,536 on CUDA). Its one-episode path would run on the CPU, so the row has no ratio; the
    clock stops after a device synchronisation.
    """
    import torch

    from coopvln_env.integrations.torchrl_batched import make_env

    dev = torch.device(device)
    sync = (lambda: torch.cuda.synchronize(dev)) if dev.type == "cuda" else (lambda: None)
    env = make_env(e, seed=0, device=dev, **{"obs_mode": "indices", **options})
    gen = torch.Generator(device=dev).manual_seed(0)
    policy = _random_policy("agents", gen)
    state = {"td": env.reset()}

    def step():
        td = env.rollout(
            rollout_len, policy, break_when_any_done=False, auto_reset=False, tensordict=state["td"]
        )
        state["td"] = env.maybe_reset(td[..., -1]["next"]).exclude(*END_KEYS)
        sync()
        return rollout_len * e

    step()  # warm-up (CUDA kernels, allocator)
    steps, secs = _timed(step, min_seconds, 2)
    rate = steps / secs
    row = {
        "trainer": "torchrl-device",
        "device": str(dev),
        "num_envs": e,
        "batched_env_steps_per_second": round(rate, 1),
        "batched_agent_steps_per_second": round(rate * env.n_agents, 1),
        "obs_mode": "indices",
    }
    if dev.type == "cuda":
        row["device_name"] = torch.cuda.get_device_name(dev)
    env.close()
    logger.info("torchrl on %s E=%d: %.0f env-steps/s", dev, e, rate)
    return row


def sb3_rows(batches, options: dict, min_seconds: float, rollout_len: int) -> list[dict]:
    from coopvln_env.integrations.sb3 import make_batched_vec_env, make_vec_env

    rng = np.random.default_rng(0)

    def sample(masks: np.ndarray) -> np.ndarray:
        return np.where(masks, rng.random(masks.shape), -1.0).argmax(-1)

    rows = []
    for e in batches:
        venv = make_batched_vec_env(e, seed=0, **options)
        venv.reset()
        n = venv.venv.num_agents

        def batched_step(venv=venv, e=e):
            for _ in range(rollout_len):
                venv.step(sample(venv.action_masks()))
            return rollout_len * e

        steps, secs = _timed(batched_step, min_seconds, 2)
        batched = steps / secs
        venv.close()
        copies = min(e, ONE_EPISODE_MAX_COPIES)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            single = make_vec_env(copies, **options)
            single.reset()

            def one_step(single=single, copies=copies):
                for _ in range(rollout_len):
                    single.step(sample(single.action_masks()))
                return rollout_len * copies

            steps, secs = _timed(one_step, min_seconds, 1)
            single.close()
        rows.append(_row("sb3", e, batched, steps / secs, copies, n))
        logger.info("sb3 E=%d: %.0f vs %.0f env-steps/s", e, batched, steps / secs)
    return rows


def _legal_dict_actions(obs_per_env: list[dict], rng) -> list[dict]:
    """A random legal ``{"move", "send"}`` for every agent in RLlib's per-env observation dicts
    (uniform over the legal moves and sends of ``action_mask``, as a masked policy samples)."""
    keys = [(s, a) for s, obs in enumerate(obs_per_env) for a in obs]
    if not keys:
        return [{} for _ in obs_per_env]
    masks = np.stack([obs_per_env[s][a]["action_mask"] for s, a in keys]) > 0
    k1 = masks.shape[1] - 2
    noise = rng.random(masks.shape)
    move = np.where(masks[:, :k1], noise[:, :k1], -1.0).argmax(1).tolist()
    send = np.where(masks[:, k1:], noise[:, k1:], -1.0).argmax(1).tolist()
    out: list[dict] = [{} for _ in obs_per_env]
    for (s, a), m, b in zip(keys, move, send):
        out[s][a] = {"move": m, "send": b}
    return out


def rllib_rows(batches, options: dict, min_seconds: float, rollout_len: int) -> list[dict]:
    """Two rows per E: ``rllib``, RLlib's own collection loop (``MultiAgentEnvRunner.sample`` with
    the masked PPO module, untrained: random legal actions) over the vectorized env
    (:class:`CoopVLNEnvRunner`, E slots) against RLlib's vectorization of the one-episode env
    (``SyncVectorMultiAgentEnv`` of E copies); and ``rllib-env``, the two envs' ``step`` alone
    under random legal actions. The runner counts RLlib's env steps (a slot's restart step is
    none); the env rows count E per ``step``."""
    from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner
    from ray.rllib.env.vector.sync_vector_multi_agent_env import SyncVectorMultiAgentEnv

    from coopvln_env.integrations.rllib import (
        CoopVLNEnvRunner,
        CoopVLNMultiAgentEnv,
        CoopVLNVectorMultiAgentEnv,
        ppo_config,
    )

    rng = np.random.default_rng(0)

    def env_rate(env, e: int, min_calls: int) -> float:
        state = {"obs": env.reset(seed=0)[0]}

        def step():
            for _ in range(rollout_len):
                state["obs"] = env.step(_legal_dict_actions(state["obs"], rng))[0]
            return rollout_len * e

        steps, secs = _timed(step, min_seconds, min_calls)
        env.close()
        return steps / secs

    def runner_rate(runner, e: int) -> float:
        runner.sample(num_timesteps=e)  # the first reset and forward pass

        def step():
            return sum(len(ep) for ep in runner.sample(num_timesteps=rollout_len * e))

        steps, secs = _timed(step, min_seconds, 1)
        runner.stop()
        return steps / secs

    env_rows, runner_rows = [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium's re-registration of RLlib's env id, ...
        for e in batches:
            copies = min(e, ONE_EPISODE_MAX_COPIES)
            vec = CoopVLNVectorMultiAgentEnv(e, options, seed=0)
            n = vec.num_agents
            batched = env_rate(vec, e, 2)
            one = SyncVectorMultiAgentEnv([lambda: CoopVLNMultiAgentEnv(options)] * copies)
            single = env_rate(one, copies, 1)
            env_rows.append(_row("rllib-env", e, batched, single, copies, n))
            logger.info("rllib env E=%d: %.0f vs %.0f env-steps/s", e, batched, single)

            config = ppo_config(options, num_envs=e).env_runners(num_env_runners=0)
            batched = runner_rate(CoopVLNEnvRunner(config=config), e)
            config = ppo_config(options, vectorized=False, num_envs=copies).env_runners(num_env_runners=0)
            single = runner_rate(MultiAgentEnvRunner(config=config), copies)
            runner_rows.append(_row("rllib", e, batched, single, copies, n))
            logger.info("rllib runner E=%d: %.0f vs %.0f env-steps/s", e, batched, single)
    return runner_rows + env_rows


def _row(trainer: str, e: int, batched: float, single: float, copies: int, n: int) -> dict:
    return {
        "trainer": trainer,
        "num_envs": e,
        "batched_env_steps_per_second": round(batched, 1),
        "one_episode_env_steps_per_second": round(single, 1),
        "batched_agent_steps_per_second": round(batched * n, 1),
        "one_episode_agent_steps_per_second": round(single * n, 1),
        "ratio": round(batched / single, 2),
        "one_episode_copies": copies,
    }


def run_trainers_bench(
    trainers: tuple[str, ...] | None = None,
    batches: tuple[int, ...] = BATCHES,
    quick: bool = False,
    device: str | None = None,
    device_batch: int | None = None,
    **options,
) -> list[dict]:
    """One row per (installed trainer, E); a trainer that is not installed gets one ``skipped`` row.

    Args:
        trainers: names among :data:`TRAINERS` (default: all).
        batches: the E of the rows.
        quick: short windows (a smoke test; the numbers are noisy).
        device: add the ``torchrl-device`` row: the batched TorchRL env over the torch core on
            this device (``cuda``, ``cpu``), when TorchRL is installed and TorchRL is benched.
        device_batch: its E (default: ``env_bench.DEVICE_BATCH`` of the device type, as for
            ``bench env --device``).
        **options: env options (world flags, EnvConfig fields), the same for both paths.
    """
    options = {"budget": 3, **options}
    min_seconds, rollout_len = (0.05, 4) if quick else (1.0, 16)
    rows: list[dict] = []
    with _one_torch_thread():
        for trainer in trainers or TRAINERS:
            rows.extend(_trainer_rows(trainer, batches, options, min_seconds, rollout_len))
        if device is not None and "torchrl" in (trainers or TRAINERS) and installed("torchrl"):
            e = device_batch or DEVICE_BATCH.get(device.split(":")[0], 1024)
            rows.append(torchrl_device_row(device, e, options, min_seconds, rollout_len))
    return rows


class _one_torch_thread:
    """Both paths run torch with one intra-op thread: on a shared 2-core host, torch's default pool
    spins against the other processes (7x slower small ops, measured), for either path alike."""

    def __enter__(self):
        try:
            import torch
        except ImportError:
            self._torch = None
            return self
        self._torch, self._threads = torch, torch.get_num_threads()
        torch.set_num_threads(1)
        return self

    def __exit__(self, *exc):
        if self._torch is not None:
            self._torch.set_num_threads(self._threads)


def _trainer_rows(trainer: str, batches, options: dict, min_seconds: float, rollout_len: int) -> list[dict]:
    if trainer not in TRAINERS:
        raise ConfigError(f"unknown trainer {trainer!r}; choose from {list(TRAINERS)}")
    if not installed(trainer):
        return [{"trainer": trainer, "skipped": f"needs {', '.join(MODULES[trainer])}"}]
    measure = {"torchrl": torchrl_rows, "sb3": sb3_rows, "rllib": rllib_rows}[trainer]
    return measure(batches, options, min_seconds, rollout_len)


def format_rows(rows: list[dict]) -> str:
    """A plain-text table of :func:`run_trainers_bench` rows."""
    lines = [
        f"{'trainer':9} {'E':>5} {'batched env-steps/s':>20} {'one-episode env-steps/s':>24} {'ratio':>7}"
    ]
    for r in rows:
        if "skipped" in r:
            lines.append(f"{r['trainer']:9} skipped: {r['skipped']}")
            continue
        if "device" in r:  # the device row: the batched path only
            lines.append(
                f"{r['trainer']:9} {r['num_envs']:>5} {r['batched_env_steps_per_second']:>20,.0f} "
                f"{'(on ' + r['device'] + '; agent-steps/s ' + format(r['batched_agent_steps_per_second'], ',.0f') + ')':>24}"
            )
            continue
        lines.append(
            f"{r['trainer']:9} {r['num_envs']:>5} {r['batched_env_steps_per_second']:>20,.0f} "
            f"{r['one_episode_env_steps_per_second']:>24,.0f} {r['ratio']:>7.1f}x"
        )
    return "\n".join(lines)
