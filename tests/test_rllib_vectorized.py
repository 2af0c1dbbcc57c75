"""RLlib, vectorized: one env runner steps E episodes over one core (``CoopVLNVectorMultiAgentEnv``).

Checked here: RLlib's env checker passes; each slot's episodes are the ParallelEnv's, step by
step, for a fixed legal policy; RLlib's runner keeps one correct episode per slot-episode; the
illegal-move counter counts; PPO trains through it with no illegal move, with the token channel
(``message_source="token"``) too. (ray is not in the test extra: every test skips without it.)
"""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("ray.rllib")

from coopvln_env.errors import ActionError, ConfigError  # noqa: E402

SEED = 4343  # a procedural world of this file's own
OPTIONS = {"max_steps": 6, "budget": 2}
TOKENS = {"message_source": "token", "vocab_size": 4, "message_tokens": 2}


@pytest.fixture(scope="module")
def world():
    from coopvln_env.worlds import load_world
    from tests.helpers import tiny_procedural_config

    return load_world(procedural_config=replace(tiny_procedural_config(), seed=SEED))


def _vector(world, e: int, **options):
    from coopvln_env.integrations.rllib import CoopVLNVectorMultiAgentEnv

    return CoopVLNVectorMultiAgentEnv(e, {"world_obj": world, **OPTIONS, **options}, seed=1)


def _policy(mask: np.ndarray, episode: int, agent: int, step: int) -> dict:
    """A legal ``{"move", "send"}`` that depends only on (episode, agent, step): the same in both envs.

    STOP is one legal move among several, so agents stop early or late or time out; in every third
    episode agent_0 STOPs on its last step while agent_1 walks on and times out on that very step
    (the mixed end that RLlib's own wrapper misses).
    """
    k1 = len(mask) - 2
    moves, sends = np.flatnonzero(mask[:k1]), np.flatnonzero(mask[k1:])
    h = episode * 7919 + agent * 104729 + step * 1299709
    send = int(sends[(h // 7) % len(sends)])
    if episode % 3 == 0:
        walks = moves[moves < k1 - 1]  # not STOP (K, the last move)
        last = step == OPTIONS["max_steps"] - 1
        if agent == 0 and last or not len(walks):
            return {"move": k1 - 1, "send": send}
        return {"move": int(walks[h % len(walks)]), "send": send}
    return {"move": int(moves[h % len(moves)]), "send": send}


def _actions(obs: dict, infos: dict, episode: int, agents: list[str]) -> dict:
    return {
        a: _policy(o["action_mask"], episode, agents.index(a), int(infos[a]["step"])) for a, o in obs.items()
    }


@pytest.mark.parametrize("options", [{}, TOKENS], ids=["default", "token"])
def test_rllib_env_checker_passes(world, options):
    from ray.rllib.utils.pre_checks.env import check_multiagent_environments

    from coopvln_env.integrations.rllib import CoopVLNMultiAgentEnv

    env = _vector(world, 4, **options)
    obs, infos = env.reset(seed=0)
    before = env.core.episode_index.copy()
    check_multiagent_environments(env.envs[2])  # a slot on its own: a one-slot copy, same code
    check_multiagent_environments(CoopVLNMultiAgentEnv({"world_obj": world, **OPTIONS, **options}))
    # The shared batch is untouched by the slot's own reset and step.
    np.testing.assert_array_equal(env.core.episode_index, before)
    assert (env.core.steps == 0).all()
    one = CoopVLNMultiAgentEnv({"world_obj": world, **OPTIONS, **options})
    assert env.single_observation_space == one.observation_space
    assert env.single_action_space == one.action_space
    assert [set(o) for o in obs] == [{"agent_0", "agent_1"}] * 4
    assert all(env.single_observation_space["agent_0"].contains(o["agent_0"]) for o in obs)


def _vector_streams(env, steps: int) -> list[dict]:
    """Run ``env`` under :func:`_policy`; every slot-episode that finished, step by step."""
    agents = env.possible_agents
    obs, infos = env.reset(seed=0)
    current = [
        {"episode": int(env.core.episode_index[s]), "obs": [obs[s]], "steps": []} for s in range(env.num_envs)
    ]
    done = []
    for _ in range(steps):
        acts = [
            {} if not obs[s] else _actions(obs[s], infos[s], current[s]["episode"], agents)
            for s in range(env.num_envs)
        ]
        pending = [c is None for c in current]
        obs, rew, term, trunc, infos = env.step(acts)
        for s in range(env.num_envs):
            if pending[s]:  # the restart step: a new episode's first observation
                assert (
                    rew[s] == dict.fromkeys(agents, 0.0)
                    and not term[s]["__all__"]
                    and not trunc[s]["__all__"]
                )
                assert set(obs[s]) == set(agents)
                current[s] = {"episode": int(env.core.episode_index[s]), "obs": [obs[s]], "steps": []}
                continue
            current[s]["steps"].append((acts[s], obs[s], rew[s], term[s], trunc[s], infos[s]))
            if term[s]["__all__"] or trunc[s]["__all__"]:
                done.append(current[s])
                current[s] = None
                obs[s], infos[s] = {}, {}
    return done


def _parallel_stream(world, episode: int) -> dict:
    """The same episode through the one-episode env (the ParallelEnv behind RLlib's interface)."""
    from coopvln_env.integrations.rllib import CoopVLNMultiAgentEnv

    env = CoopVLNMultiAgentEnv({"world_obj": world, **OPTIONS})
    agents = env.possible_agents
    obs, infos = env.reset(options={"episode_index": episode})
    stream = {"episode": episode, "obs": [obs], "steps": []}
    while True:
        acts = _actions(obs, infos, episode, agents)
        obs, rew, term, trunc, infos = env.step(acts)
        stream["steps"].append((acts, obs, rew, term, trunc, infos))
        if term["__all__"] or trunc["__all__"]:
            stream["stopped"] = [env.par_env.stopped(a) for a in agents]
            return stream


def _assert_obs_equal(got: dict, want: dict) -> None:
    assert set(got) == set(want)
    for a in want:
        np.testing.assert_allclose(got[a]["observations"], want[a]["observations"], rtol=1e-6, atol=1e-7)
        np.testing.assert_array_equal(got[a]["action_mask"], want[a]["action_mask"])


def test_each_slot_runs_the_parallel_envs_episodes(world):
    env = _vector(world, 8, episode_order="sequential")
    streams = _vector_streams(env, 5 * OPTIONS["max_steps"])
    records = {(r.episode_index, tuple(r.steps)): r for r in env.pop_episodes()}
    assert len(streams) >= 24, "expected several episodes per slot"
    endings = {"mixed": 0, "terminated": 0, "truncated": 0}
    for got in streams:
        want = _parallel_stream(world, got["episode"])
        _assert_obs_equal(got["obs"][0], want["obs"][0])
        assert len(got["steps"]) == len(want["steps"]), got["episode"]
        for g, w in zip(got["steps"], want["steps"]):
            assert g[0] == w[0]  # the same actions, so the same observations came before
            _assert_obs_equal(g[1], w[1])
            assert g[2].keys() == w[2].keys()
            np.testing.assert_allclose(list(g[2].values()), list(w[2].values()), rtol=1e-5, atol=1e-6)
            assert g[3] == w[3] and g[4] == w[4]  # terminateds, truncateds, "__all__" included
            assert g[5] == w[5]  # infos: viewpoint, step, transmissions, success, distance, ...
        last_term, last_trunc = got["steps"][-1][3], got["steps"][-1][4]
        flags = {a: (last_term[a], last_trunc[a]) for a in last_term if a != "__all__"}
        if len({f for f in flags.values()}) > 1:
            endings["mixed"] += 1
        endings["terminated" if last_term["__all__"] else "truncated"] += 1
        # The per-agent outcome the env records: the ParallelEnv's final infos and returns.
        final = {}
        for *_, infos in want["steps"]:
            final.update(infos)
        steps = [final[a]["step"] for a in env.possible_agents]
        rec = records[(got["episode"], tuple(steps))]
        assert rec.success == [final[a]["success"] for a in env.possible_agents]
        assert rec.transmissions == [final[a]["transmissions_used"] for a in env.possible_agents]
        assert rec.stopped == want["stopped"]
        np.testing.assert_allclose(
            rec.distance_to_goal, [final[a]["distance_to_goal"] for a in env.possible_agents]
        )
        returns = [sum(s[2].get(a, 0.0) for s in want["steps"]) for a in env.possible_agents]
        np.testing.assert_allclose(rec.returns, returns, rtol=1e-5, atol=1e-5)
        assert rec.illegal_moves == 0
    assert endings["mixed"] and endings["terminated"] and endings["truncated"], endings


def test_vector_env_refuses_what_it_cannot_step(world):
    env = _vector(world, 3)
    with pytest.raises(ActionError, match="before reset"):
        env.step([{}] * 3)
    obs, _ = env.reset(seed=0)
    stop = env.core.STOP
    acts = [{a: {"move": stop, "send": 0} for a in o} for o in obs]
    with pytest.raises(ActionError, match="no action for live agent agent_1"):
        env.step([acts[0], {"agent_0": acts[1]["agent_0"]}, acts[2]])
    with pytest.raises(ActionError, match="unknown agent"):
        env.step([acts[0], {**acts[1], "agent_9": acts[1]["agent_0"]}, acts[2]])
    with pytest.raises(ActionError, match="one action dict per slot"):
        env.step(acts[:2])
    # Every agent STOPs: every slot ends at once (terminated), then restarts with no actions.
    obs, rew, term, trunc, _ = env.step(acts)
    assert all(t["__all__"] and not u["__all__"] for t, u in zip(term, trunc))
    obs, rew, term, trunc, _ = env.step([{}] * 3)
    assert all(set(o) == {"agent_0", "agent_1"} for o in obs) and not any(t["__all__"] for t in term)
    with pytest.raises(ConfigError, match="observation"):
        _vector(world, 2, message_source="action")
    with pytest.raises(ConfigError, match="token message actions only, not \\['to'\\]"):
        _vector(world, 2, addressing="direct")  # recipients: no RLlib action part for them
    tokens = _vector(world, 2, **TOKENS)
    obs, _ = tokens.reset(seed=0)
    acts = [{a: {"move": stop, "send": 0} for a in o} for o in obs]
    with pytest.raises(ActionError, match="'message': 2 ids in \\[0, 4\\)"):
        tokens.step(acts)
    with pytest.raises(ActionError, match="message must be 2 token ids"):
        tokens.step([{a: {"move": stop, "send": 0, "message": np.zeros(3, int)} for a in o} for o in obs])


def _runner(world, e: int, **env_options):
    from coopvln_env.integrations.rllib import CoopVLNEnvRunner, ppo_config

    config = ppo_config({"world_obj": world, **OPTIONS, **env_options}, num_envs=e).env_runners(
        num_env_runners=0
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return CoopVLNEnvRunner(config=config)


def test_runner_keeps_one_episode_per_slot_episode(world):
    """RLlib's own bookkeeping over the slots: its finished episodes are the env's, agent by agent."""
    from coopvln_env.integrations.rllib import CoopVLNVectorMultiAgentEnv

    runner = _runner(world, 8)
    assert isinstance(runner.env, CoopVLNVectorMultiAgentEnv) and runner.num_envs == 8
    episodes = runner.sample(num_timesteps=8 * 4 * OPTIONS["max_steps"])
    done = [ep for ep in episodes if ep.is_done]
    records = runner.env.pop_episodes()
    assert len(done) == len(records) >= 16

    def key(steps, returns):
        return tuple(steps), tuple(round(float(r), 4) for r in returns)

    agents = runner.env.possible_agents
    got = sorted(
        key(
            [len(ep.agent_episodes[a]) for a in agents],
            [ep.agent_episodes[a].get_return() for a in agents],
        )
        for ep in done
    )
    assert got == sorted(key(r.steps, r.returns) for r in records)
    assert all(len(ep) == max(len(ep.agent_episodes[a]) for a in agents) for ep in done)
    assert runner.env.pop_illegal_moves() == 0  # the masked module samples legal actions only
    # Unmasked random actions (RLlib's random_actions samples the action space) are counted.
    runner.sample(num_timesteps=8 * OPTIONS["max_steps"], random_actions=True, force_reset=True)
    assert runner.env.illegal_moves > 0
    runner.stop()


def _assert_same(got, want, where="batch") -> None:
    assert type(got) is type(want), where
    if isinstance(want, dict):
        assert list(got) == list(want), where
        for k in want:
            _assert_same(got[k], want[k], f"{where}[{k!r}]")
    elif isinstance(want, (list, tuple)):
        assert len(got) == len(want), where
        for i, (g, w) in enumerate(zip(got, want)):
            _assert_same(g, w, f"{where}[{i}]")
    else:
        np.testing.assert_array_equal(got, want, err_msg=where)


def test_runner_pipeline_finds_episodes_as_rllibs_pieces_do(world):
    """The runner's two module-to-env pieces (a dict lookup where RLlib scans all E episodes)
    return what RLlib's own return, on every call of a real sampling run."""
    import copy

    from ray.rllib.connectors.module_to_env import ListifyDataForVectorEnv, UnBatchToIndividualItems

    runner = _runner(world, 6)
    originals = (ListifyDataForVectorEnv, UnBatchToIndividualItems)
    fast = [
        p for p in runner._module_to_env.connectors if isinstance(p, originals) and type(p) not in originals
    ]
    assert len(fast) == 2
    calls = []
    for piece in fast:
        original = next(c for c in type(piece).__mro__ if c in originals)

        class Both(type(piece)):
            def __call__(self, *, batch, original=original, **kwargs):
                want = original.__call__(self, batch=copy.deepcopy(batch), **kwargs)
                got = super().__call__(batch=batch, **kwargs)
                _assert_same(got, want)
                calls.append(original.__name__)
                return got

        piece.__class__ = Both
    runner.sample(num_timesteps=6 * 3 * OPTIONS["max_steps"])  # episodes end and restart on the way
    assert len(calls) >= 2 * 3 * OPTIONS["max_steps"]
    runner.stop()


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, ignore_reinit_error=True)
    yield ray
    ray.shutdown()


@pytest.mark.parametrize("options", [{}, TOKENS], ids=["default", "token"])
@pytest.mark.parametrize("vectorized", [True, False])
def test_ppo_trains_through_the_vectorized_env(local_ray, vectorized, options):
    """And through the one-episode env, in RLlib's own SyncVectorMultiAgentEnv of copies; with the
    token channel, the ids are sampled by the module (one categorical per token) under the mask."""
    from coopvln_env.integrations.rllib import CoopVLNMultiAgentEnv, CoopVLNVectorMultiAgentEnv, ppo_config

    e = 16 if vectorized else 2
    config = (
        ppo_config({"budget": 1, "max_steps": 10, **options}, vectorized=vectorized, num_envs=e)
        .env_runners(num_env_runners=0)
        .learners(num_learners=0)
        .training(train_batch_size_per_learner=320, minibatch_size=160, num_epochs=2)
    )
    algo = config.build_algo()
    env = algo.env_runner.env
    assert env.num_envs == e
    if vectorized:
        assert isinstance(env, CoopVLNVectorMultiAgentEnv)
    else:
        assert isinstance(env.envs[0].unwrapped, CoopVLNMultiAgentEnv)
    losses, illegal = [], 0
    for _ in range(2):
        r = algo.train()
        losses.append(float(r["learners"]["shared"]["total_loss"]))
        illegal += int(r["env_runners"]["illegal_moves"])
        runners = r["env_runners"]
    algo.stop()
    assert runners["num_env_steps_sampled_lifetime"] >= 640 and runners["num_episodes_lifetime"] > 16
    assert runners["episode_len_mean"] <= 10
    assert illegal == 0 and losses[0] != losses[1]
