"""Other trainers consume the env as they are: TorchRL's PettingZooWrapper and SuperSuit's vector env.

(RLlib needs ``FlattenObservations(multi_agent=True)``; its 700 MB install stays out of the test
extra, so that test runs only where ray is installed.)
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from coopvln_env.pettingzoo_env import CoopVLNParallelEnv


def test_torchrl_wrapper_specs_and_rollout(corridor_world):
    pytest.importorskip("torchrl")
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = PettingZooWrapper(
            CoopVLNParallelEnv(corridor_world, split="val_unseen", absorbing=True), use_mask=True, seed=0
        )
        check_env_specs(env)
        td = env.rollout(10)
    assert td["agent", "observation", "candidates"].shape[1:] == (2, 15, 8)
    assert set(td["agent", "action"].keys()) == {"move", "send", "message"}


def test_supersuit_vector_env_with_absorbing_agents(corridor_world):
    ss = pytest.importorskip("supersuit")
    env = CoopVLNParallelEnv(corridor_world, split="val_unseen", absorbing=True)
    venv = ss.pettingzoo_env_to_vec_env_v1(env)
    obs, _ = venv.reset(seed=0)
    assert obs["candidates"].shape == (2, 15, 8)
    for _ in range(30):
        acts = {
            "move": np.full(2, 15),
            "send": np.zeros(2, dtype=np.int64),
            "message": np.zeros((2, 512), np.float32),
        }
        obs, rew, term, trunc, _ = venv.step(acts)
        assert rew.shape == (2,)


def test_rllib_flattened_observations(corridor_world):
    pytest.importorskip("ray.rllib")
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    env = ParallelPettingZooEnv(CoopVLNParallelEnv(corridor_world, split="val_unseen", absorbing=True))
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"agent_0", "agent_1"}


# ----------------------------------------------------------------- coopvln_env.integrations
# Each trainer trains for real (at least one optimisation step), the loss moves, and no illegal
# move (padded slot, send without budget) is chosen; each fix is tested against its failure.

import subprocess  # noqa: E402
import sys  # noqa: E402

from coopvln_env.integrations import FlatDiscreteParallelEnv, count_illegal, flat_discrete_env  # noqa: E402


def _first_legal_move(obs: dict) -> int:
    return int(np.flatnonzero(obs["move_mask"][:-1])[0])


def test_integrations_import_no_torch():
    code = "import sys, coopvln_env.integrations, coopvln_env.integrations.rllib, coopvln_env.integrations.torchrl, coopvln_env.integrations.sb3, coopvln_env.integrations.benchmarl; sys.exit('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0, (
        "importing the adapters imported torch"
    )


def test_flat_wrapper_masks_and_pettingzoo_api(corridor_world):
    from pettingzoo.test import parallel_api_test

    env = flat_discrete_env(world_obj=corridor_world, split="val_unseen", absorbing=True)
    assert env.action_space("agent_0").n == 32
    obs, _ = env.reset(seed=0)
    o = obs["agent_0"]
    inner = env.env.core
    assert o["action_mask"].dtype == np.int8 and o["observation"].dtype == np.float32
    assert env.observation_space("agent_0")["observation"].contains(o["observation"])
    legal = np.flatnonzero(o["action_mask"])
    assert all(a // 2 <= inner.max_candidates for a in legal)
    parallel_api_test(flat_discrete_env(world_obj=corridor_world, split="val_unseen"), num_cycles=30)
    with pytest.raises(Exception, match="message_source"):
        FlatDiscreteParallelEnv(CoopVLNParallelEnv(corridor_world, split="val_unseen"))


def test_flat_wrapper_masked_random_policy_is_never_illegal(corridor_world):
    env = flat_discrete_env(world_obj=corridor_world, split="val_unseen", budget=1)
    rng, bad = np.random.default_rng(0), 0
    for ep in range(5):
        obs, _ = env.reset(seed=ep)
        while env.agents:
            acts = {a: int(rng.choice(np.flatnonzero(obs[a]["action_mask"]))) for a in env.agents}
            obs, _, _, _, infos = env.step(acts)
            bad += count_illegal(infos)
    assert bad == 0


def _mixed_end_actions(obs, step, last):
    """agent_0 walks then STOPs on the last step; agent_1 walks and hits max_steps on the same step."""
    stop = len(obs["agent_0"]["move_mask"]) - 1
    return {
        "agent_0": {"move": stop if step == last else _first_legal_move(obs["agent_0"]), "send": 0},
        "agent_1": {"move": _first_legal_move(obs["agent_1"]), "send": 0},
    }


def test_rllib_wrapper_misses_mixed_stop_and_truncation(corridor_world):
    """The failure: RLlib's own wrapper sets neither __all__ when the last agents end differently."""
    pytest.importorskip("ray.rllib")
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    env = ParallelPettingZooEnv(
        CoopVLNParallelEnv(corridor_world, split="val_unseen", max_steps=2, message_source="observation")
    )
    obs, _ = env.reset(seed=0)
    for step in range(2):
        obs, _, term, trunc, _ = env.step(_mixed_end_actions(obs, step, 1))
    assert not env.par_env.agents and not term["__all__"] and not trunc["__all__"]


@pytest.mark.parametrize("absorbing", [False, True])
def test_rllib_env_ends_mixed_stop_and_truncation(corridor_world, absorbing):
    pytest.importorskip("ray.rllib")
    from coopvln_env.integrations.rllib import CoopVLNMultiAgentEnv, episode_end_flags

    assert episode_end_flags(
        {"agent_0": True, "agent_1": False}, {"agent_0": False, "agent_1": True}, []
    ) == (
        False,
        True,
    )
    env = CoopVLNMultiAgentEnv(
        {"world_obj": corridor_world, "split": "val_unseen", "max_steps": 2, "absorbing": absorbing}
    )
    obs, _ = env.reset(seed=0)
    assert env.agents == ["agent_0", "agent_1"]
    flat = {a: {"move_mask": None} for a in obs}
    for step in range(2):
        raw = env.par_env.core  # masks of the raw observation, for the scripted moves
        for i, a in enumerate(env.possible_agents):
            flat[a] = {"move_mask": raw._observe()["move_mask"][0, i]}
        obs, _, term, trunc, _ = env.step(_mixed_end_actions(flat, step, 1))
    assert term["agent_0"] and trunc["agent_1"]
    assert trunc["__all__"] and not term["__all__"]
    env.reset(seed=1)  # and the next episode starts cleanly


def test_rllib_env_lists_a_finishing_agent_for_its_last_step(corridor_world):
    """RLlib's env check needs every agent of a step's return in ``agents`` (it failed at random
    when an agent STOPped at its first step); the finished agent leaves on the next step."""
    pytest.importorskip("ray.rllib")
    from coopvln_env.integrations.rllib import CoopVLNMultiAgentEnv

    env = CoopVLNMultiAgentEnv({"world_obj": corridor_world, "split": "val_unseen"})
    obs, _ = env.reset(seed=0)
    stop = env.par_env.core.STOP
    walk = int(np.flatnonzero(obs["agent_1"]["action_mask"][:stop])[0])
    obs, _, term, _, _ = env.step(
        {"agent_0": {"move": stop, "send": 0}, "agent_1": {"move": walk, "send": 0}}
    )
    assert term["agent_0"] and set(obs) <= set(env.agents) == {"agent_0", "agent_1"}
    obs, _, _, _, _ = env.step({"agent_1": {"move": stop, "send": 0}})
    assert "agent_0" not in obs and "agent_0" not in env.agents


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    pytest.importorskip("ray.rllib")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, ignore_reinit_error=True)
    yield ray
    ray.shutdown()


def test_rllib_ppo_trains_with_masks(local_ray):
    from coopvln_env.integrations.rllib import ppo_config

    config = (
        ppo_config({"budget": 1, "max_steps": 10})
        .env_runners(num_env_runners=0)
        .learners(num_learners=0)
        .training(train_batch_size_per_learner=200, minibatch_size=100, num_epochs=2)
    )
    algo = config.build_algo()
    losses, illegal = [], 0
    for _ in range(2):
        r = algo.train()
        losses.append(float(r["learners"]["shared"]["total_loss"]))
        illegal += int(r["env_runners"]["illegal_moves"])
        steps = r["env_runners"]["num_env_steps_sampled_lifetime"]
    algo.stop()
    assert steps >= 400 and illegal == 0 and losses[0] != losses[1]


def test_torchrl_one_agent_stops_first_episode_goes_on(corridor_world):
    pytest.importorskip("torchrl")
    import torch

    from coopvln_env.integrations.torchrl import ACTION_KEY, MASK_KEY, make_env

    with pytest.raises(Exception, match="absorbing"):
        make_env(world_obj=corridor_world, split="val_unseen", absorbing=False)
    env = make_env(world_obj=corridor_world, split="val_unseen", max_steps=4)
    td = env.reset()
    stop = 2 * 15  # move K, no send
    walked = 0
    for _ in range(4):
        legal = td[MASK_KEY][1].nonzero().flatten()
        td[ACTION_KEY] = torch.tensor([stop, int(legal[legal < stop][0])])
        td = env.step(td)
        nxt = td["next"]
        if nxt["done"].item():
            break
        walked += 1
        assert nxt[MASK_KEY][0].nonzero().flatten().tolist() == [stop]  # agent_0 absorbed: only STOP
        td = nxt
    assert walked >= 2, "the episode ended at the first STOP while agent_1 was still walking"


def test_torchrl_mappo_example_trains():
    pytest.importorskip("torchrl")
    row = _run_example("torchrl_mappo.py")
    assert row["illegal_moves"] == 0 and row["first_loss"] != row["last_loss"]


def test_sb3_maskable_ppo_trains():
    pytest.importorskip("sb3_contrib")
    pytest.importorskip("supersuit")
    from sb3_contrib import MaskablePPO

    from coopvln_env.integrations.sb3 import make_vec_env

    venv = make_vec_env(1, budget=1)
    model = MaskablePPO("MlpPolicy", venv, n_steps=32, batch_size=32, n_epochs=1, seed=0, verbose=0)
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=128)
    after = list(model.policy.parameters())
    assert any(not np.allclose(b.numpy(), a.detach().numpy()) for b, a in zip(before, after))
    assert venv.illegal_moves == 0 and model.num_timesteps >= 128


def test_benchmarl_mappo_example_trains():
    pytest.importorskip("benchmarl.experiment", reason="BenchMARL: pip install benchmarl==1.5.2 --no-deps")
    row = _run_example("benchmarl_mappo.py")
    assert row["illegal_moves"] == 0 and row["iterations"] >= 1 and row["first_loss"] != row["last_loss"]


def test_rllib_ppo_with_env_runner_processes():
    """The path past one machine: env runners in their own processes sample and PPO trains."""
    pytest.importorskip("ray.rllib")
    row = _run_example("rllib_ppo.py", "--iterations", "2", "--batch", "400", "--num-env-runners", "2")
    assert row["iterations"] == 2 and row["env_steps"] >= 800
    assert row["illegal_moves"] == 0 and row["first_loss"] != row["last_loss"]


def _run_example(name: str, *args: str) -> dict:
    import json
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "examples" / name
    proc = subprocess.run(
        [sys.executable, str(script), *(args or ("--smoke",))], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads([line for line in proc.stdout.splitlines() if line.startswith("{")][-1])


# ----------------------------------------------------------------- the batched adapters
# The batched TorchRL env and the SB3 VecEnv step the vectorized core; they are checked on a
# procedural world of their own (seed 4242, used by no other test) against the ParallelEnv.

from dataclasses import replace  # noqa: E402

BATCHED_SEED = 4242


@pytest.fixture(scope="module")
def batched_world():
    from coopvln_env.worlds import load_world
    from tests.helpers import tiny_procedural_config

    return load_world(procedural_config=replace(tiny_procedural_config(), seed=BATCHED_SEED))


def _policy_action(mask: np.ndarray, episode: int, agent: int, step: int) -> int:
    """A legal flat action that depends only on (episode, agent, step): the same in both envs."""
    legal = np.flatnonzero(mask)
    return int(legal[(episode * 7919 + agent * 104729 + step * 1299709) % len(legal)])


def test_batched_adapters_import_no_torch():
    code = "import sys, coopvln_env.integrations.batched, coopvln_env.integrations.gym_vector, coopvln_env.bench.trainers_bench; sys.exit('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


@pytest.mark.parametrize("num_agents", [2, 3])
def test_batched_torchrl_env_specs_and_partial_resets(batched_world, num_agents):
    pytest.importorskip("torchrl")
    import torch
    from torchrl.envs.utils import check_env_specs

    from coopvln_env.integrations.torchrl_batched import ACTION_KEY, MASK_KEY, make_env

    env = make_env(6, seed=0, world_obj=batched_world, num_agents=num_agents, max_steps=4, budget=1)
    check_env_specs(env)
    assert env.group_map == {"agents": [f"agent_{i}" for i in range(num_agents)]}
    td = env.reset()
    assert td[MASK_KEY].dtype == torch.bool and td[MASK_KEY].shape == (6, num_agents, 32)
    # Env 0 stops at once; the others walk (first legal move): only env 0 is done, and only it restarts.
    stop = 2 * env.core.max_candidates
    moves = td[MASK_KEY][..., :stop:2].float().argmax(-1) * 2
    moves[0] = stop
    td[ACTION_KEY] = moves
    out = env.step(td)["next"]
    done = out["done"].reshape(-1)
    assert done.tolist() == [True] + [False] * 5
    assert out["agents", "done"][0].all() and out["agents", "terminated"][0].all()
    assert not out["agents", "done"][1:].any()
    steps_before = env.core.steps.copy()
    episode_before = env.core.episode_index.copy()
    reset_td = out.clone()
    reset_td["_reset"] = out["done"].clone()
    after = env.reset(reset_td)
    assert not after["done"].any()
    assert (env.core.steps.reshape(6, -1)[0] == 0).all()
    np.testing.assert_array_equal(env.core.steps.reshape(6, -1)[1:], steps_before.reshape(6, -1)[1:])
    np.testing.assert_array_equal(env.core.episode_index[1:], episode_before[1:])
    assert after[MASK_KEY][0].sum() > num_agents  # a fresh episode: moves are legal again
    # A rollout with partial resets along the way, through TorchRL's own step_and_maybe_reset.
    rollout = env.rollout(12, break_when_any_done=False)
    assert rollout["next", "done"].any() and not rollout["next", "agents", "info", "illegal_move"].any()


def _parallel_metrics(world, episode: int, options: dict) -> dict:
    """Run one episode in the ParallelEnv (flat-discrete, absorbing) under :func:`_policy_action`."""
    env = flat_discrete_env(world_obj=world, absorbing=True, **options)
    obs, _ = env.reset(options={"episode_index": episode})
    core, returns, infos = env.env.core, {a: 0.0 for a in env.possible_agents}, {}
    while env.agents:
        acts = {
            a: _policy_action(obs[a]["action_mask"], episode, i, int(core.steps[i]))
            for i, a in enumerate(env.possible_agents)
        }
        obs, rew, _, _, infos = env.step(acts)
        for a, r in rew.items():
            returns[a] += r
    agents = env.possible_agents
    return {
        "success": [bool(infos[a]["success"]) for a in agents],
        "steps": [int(infos[a]["step"]) for a in agents],
        "transmissions": [int(infos[a]["transmissions_used"]) for a in agents],
        "distance_to_goal": [float(infos[a]["distance_to_goal"]) for a in agents],
        "stopped": [env.env.stopped(a) for a in agents],
        "returns": [returns[a] for a in agents],
    }


def _check_against_parallel(world, records, options) -> None:
    assert len(records) > 64, "expected several episodes per env"
    for rec in records[:: max(1, len(records) // 40)]:  # ~40 episodes, spread over the run
        want = _parallel_metrics(world, rec.episode_index, options)
        got = rec.as_dict()
        for key in ("success", "steps", "transmissions", "stopped"):
            assert got[key] == want[key], (key, rec.episode_index)
        np.testing.assert_allclose(got["distance_to_goal"], want["distance_to_goal"])
        np.testing.assert_allclose(got["returns"], want["returns"], rtol=1e-5, atol=1e-5)
        assert rec.illegal_moves == 0


def test_batched_torchrl_rollout_matches_parallel_env_metrics(batched_world):
    pytest.importorskip("torchrl")
    import torch

    from coopvln_env.integrations.torchrl_batched import ACTION_KEY, MASK_KEY, make_env

    options = {"max_steps": 6, "budget": 2}
    env = make_env(64, seed=1, world_obj=batched_world, **options)
    core, n = env.core, env.n_agents

    def policy(tensordict):
        mask = tensordict[MASK_KEY].numpy()
        steps = core.steps.reshape(-1, n)
        acts = [
            [_policy_action(mask[e, i], int(core.episode_index[e]), i, int(steps[e, i])) for i in range(n)]
            for e in range(env.num_envs)
        ]
        tensordict[ACTION_KEY] = torch.as_tensor(acts)
        return tensordict

    env.rollout(3 * options["max_steps"], policy, break_when_any_done=False)
    _check_against_parallel(batched_world, env.episodes, options)


def test_sb3_batched_vec_env_contract_and_metrics(batched_world):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import VecEnv

    from coopvln_env.integrations.sb3 import make_batched_vec_env

    options = {"max_steps": 6, "budget": 2}
    venv = make_batched_vec_env(64, seed=1, world_obj=batched_world, **options)
    assert isinstance(venv, VecEnv) and venv.num_envs == 128
    assert venv.venv.metadata["autoreset_mode"].value == "SameStep"
    venv.seed(5)
    obs = venv.reset()
    assert obs.shape == (128, venv.observation_space.shape[0]) and obs.dtype == np.float32
    assert venv.observation_space.contains(obs[0])
    first = venv.venv.core.episode_index.copy()
    venv.seed(5)
    np.testing.assert_array_equal(venv.reset(), obs)  # a seeded reset is reproducible
    np.testing.assert_array_equal(venv.venv.core.episode_index, first)
    assert np.stack(venv.env_method("action_masks")).shape == (128, 32)
    assert venv.has_attr("action_masks") and venv.env_is_wrapped(object) == [False] * 128
    core, n = venv.venv.core, 2
    idle_seen = False
    for _ in range(3 * options["max_steps"]):
        masks = venv.action_masks()
        was_active = core.active.copy()
        steps = core.steps.copy()
        acts = np.array(
            [
                _policy_action(masks[s], int(core.episode_index[s // n]), s % n, int(steps[s]))
                for s in range(128)
            ]
        )
        assert all(masks[s, a] for s, a in enumerate(acts))
        idle = ~was_active
        if idle.any():
            idle_seen = True  # an idle slot may only STOP (without a send)
            assert (masks[idle].sum(1) == 1).all() and (masks[idle][:, 2 * core.max_candidates]).all()
        obs, rew, done, infos = venv.step(acts)
        assert obs.shape == (128, obs.shape[1]) and rew.shape == (128,) and done.dtype == bool
        assert len(infos) == 128
        for s in np.flatnonzero(done):
            assert infos[s]["terminal_observation"].shape == obs.shape[1:]
            if was_active[s]:  # the agent's own finish: its agent-episode is recorded
                assert "episode" in infos[s] and "is_success" in infos[s]
            else:  # an idle stretch ended: no agent-episode, nothing to bootstrap
                assert "episode" not in infos[s] and not infos[s]["TimeLimit.truncated"]
        for s in np.flatnonzero(~done):
            assert "terminal_observation" not in infos[s]
        assert (rew[idle & ~done] == 0).all()
    assert idle_seen and venv.illegal_moves == 0
    _check_against_parallel(batched_world, venv.venv.recorder.pop(), options)


def test_gymnasium_vector_env_same_step_autoreset(batched_world):
    from coopvln_env.integrations.gym_vector import CoopVLNVectorEnv

    env = CoopVLNVectorEnv(4, world_obj=batched_world, max_steps=3)
    obs, infos = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert obs["action_mask"].shape == (8, 32) and obs["action_mask"].dtype == np.int8
    stop = 2 * env.core.max_candidates
    obs, rew, term, trunc, infos = env.step(np.full(8, stop))  # everyone stops: every episode restarts
    assert term.all() and not trunc.any() and infos["_final_obs"].all()
    assert (env.core.steps == 0).all() and env.core.active.all()
    assert infos["final_obs"][0]["action_mask"].sum() == 1  # the last observation: STOP only
    assert obs["action_mask"][0].sum() > 1  # the new episode's first observation
    with pytest.raises(Exception, match="actions"):
        env.step(np.full(3, stop))


def test_sb3_maskable_ppo_trains_through_batched_vec_env(batched_world):
    pytest.importorskip("sb3_contrib")
    from sb3_contrib import MaskablePPO

    from coopvln_env.integrations.sb3 import make_batched_vec_env

    venv = make_batched_vec_env(8, seed=0, world_obj=batched_world, budget=1, max_steps=6)
    model = MaskablePPO("MlpPolicy", venv, n_steps=16, batch_size=64, n_epochs=1, seed=0, verbose=0)
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=512)
    after = list(model.policy.parameters())
    assert any(not np.allclose(b.numpy(), a.detach().numpy()) for b, a in zip(before, after))
    assert venv.illegal_moves == 0 and model.num_timesteps >= 512
    assert len(model.ep_info_buffer) > 0


def test_benchmarl_batched_task_specs(batched_world):
    pytest.importorskip("benchmarl.environments", reason="BenchMARL: pip install benchmarl==1.5.2 --no-deps")
    from coopvln_env.integrations.benchmarl import task

    t = task(world_obj=batched_world, max_steps=5)
    env = t.get_env_fun(num_envs=4, continuous_actions=False, seed=0, device="cpu")()
    assert env.batch_size == (4,) and t.group_map(env) == {"agents": ["agent_0", "agent_1"]}
    assert t.action_mask_spec(env)["agents", "action_mask"].shape == (2, 32)
    assert list(t.observation_spec(env)["agents"].keys()) == ["observation"]
    assert t.action_spec(env)["agents", "action"].shape == (2,)
    assert t.max_steps(env) == 6
    old = task(batched=False, world_obj=batched_world)
    assert old.get_env_fun(1, False, 0, "cpu")().batch_size == ()


def test_trainers_bench_device_row_steps_the_torch_core_on_the_device(capsys):
    """``coopvln bench trainers --device D``: the batched TorchRL env over the torch core on D
    (the GPU target's row; measured here on the CPU), batched path only, in the table too."""
    pytest.importorskip("torchrl")
    from agents.cli import main

    assert (
        main(
            [
                "bench",
                "trainers",
                "--trainer",
                "torchrl",
                "--quick",
                "--device",
                "cpu",
                "--batch",
                "8",
                "--json",
            ]
        )
        == 0
    )
    rows = json.loads(capsys.readouterr().out)
    device = [r for r in rows if r["trainer"] == "torchrl-device"]
    assert len(device) == 1 and device[0]["device"] == "cpu" and device[0]["num_envs"] == 8
    assert device[0]["batched_agent_steps_per_second"] == pytest.approx(
        2 * device[0]["batched_env_steps_per_second"], rel=0.01
    )
    assert "ratio" not in device[0]  # no one-episode path on a device
    assert main(["bench", "trainers", "--trainer", "torchrl", "--batch", "8"]) != 0  # --batch needs --device
    assert "--batch is an option of the device row" in capsys.readouterr().err


def test_trainers_bench_reports_both_paths():
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("supersuit")
    from coopvln_env.bench.trainers_bench import run_trainers_bench

    rows = run_trainers_bench(trainers=("sb3",), batches=(1, 4), quick=True, max_steps=5)
    assert [r["num_envs"] for r in rows] == [1, 4]
    for r in rows:
        assert r["batched_env_steps_per_second"] > 0 and r["one_episode_env_steps_per_second"] > 0
        assert r["ratio"] == pytest.approx(
            r["batched_env_steps_per_second"] / r["one_episode_env_steps_per_second"], rel=0.02
        )
