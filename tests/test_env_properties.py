"""Invariants under arbitrary action sequences (hypothesis), and the batched core proven equal to the ParallelEnv."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from coopvln_env.bench.naive import NaiveCoopVLN
from coopvln_env.core import EnvConfig, VectorCoopVLN
from coopvln_env.pettingzoo_env import CoopVLNParallelEnv

PRIVILEGED = ("goal", "distance", "path", "target", "teacher", "oracle", "success", "reference")
slow = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

steps_strategy = st.lists(
    st.lists(st.tuples(st.integers(0, 15), st.integers(0, 1)), min_size=3, max_size=3),
    min_size=1,
    max_size=40,
)


@slow
@given(
    budget=st.one_of(st.none(), st.integers(0, 4)),
    steps=steps_strategy,
    num_agents=st.integers(1, 3),
    seed=st.integers(0, 9),
)
def test_budget_never_exceeded_and_messages_arrive_exactly_when_sent(
    corridor_world, budget, steps, num_agents, seed
):
    env = CoopVLNParallelEnv(
        corridor_world, split="val_unseen", budget=budget, num_agents=num_agents, max_steps=12
    )
    obs, _ = env.reset(seed=seed)
    space = env.observation_space("agent_0")
    sent_total = {a: 0 for a in env.possible_agents}
    for row in steps:
        if not env.agents:
            obs, _ = env.reset()
            sent_total = {a: 0 for a in env.possible_agents}
        live = list(env.agents)
        payload = {a: np.full(512, float(i + 1), np.float32) for i, a in enumerate(env.possible_agents)}
        acts = {a: {"move": row[i][0], "send": row[i][1], "message": payload[a]} for i, a in enumerate(live)}
        # What the policy saw: the send mask allows sending exactly when budget is left.
        for a in live:
            left = None if budget is None else budget - sent_total[a]
            assert obs[a]["send_mask"][1] == int(left is None or left > 0)
        obs, _, _, _, infos = env.step(acts)
        senders = [a for a in live if infos[a]["transmitted"]]
        for a in live:
            wanted = acts[a]["send"] == 1
            assert infos[a]["transmitted"] == (wanted and (budget is None or sent_total[a] < budget))
            assert infos[a]["send_blocked"] == (wanted and not infos[a]["transmitted"])
            sent_total[a] += infos[a]["transmitted"]
            assert budget is None or infos[a]["transmissions_used"] <= budget
            assert infos[a]["transmissions_used"] == sent_total[a]
        for a in obs:
            assert space.contains(obs[a]), a
            assert not any(w in k for k in obs[a] for w in PRIVILEGED)
            others = [p for p in env.possible_agents if p != a]
            assert obs[a]["message_from"].tolist() == [int(p in senders) for p in others]
            expected = (
                np.mean([payload[p] for p in senders if p != a], axis=0)
                if any(p != a for p in senders)
                else np.zeros(512)
            )
            np.testing.assert_allclose(obs[a]["message"], expected)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    moves=st.lists(st.integers(0, 15), min_size=4, max_size=80),
    seed=st.integers(0, 5),
    budget=st.integers(0, 3),
)
def test_vector_core_equals_parallel_env_step_for_step(corridor_world, moves, seed, budget):
    """E episodes in the core == E ParallelEnvs on the same episodes (absorbing, so shapes match)."""
    e = 3
    core = VectorCoopVLN(
        corridor_world,
        num_envs=e,
        config=EnvConfig(split="val_unseen", budget=budget, autoreset=False),
        seed=seed,
    )
    envs = [
        CoopVLNParallelEnv(corridor_world, split="val_unseen", budget=budget, absorbing=True)
        for _ in range(e)
    ]
    idx = np.arange(e) % len(core.episodes)
    cobs, _ = core.reset(options={"episode_indices": idx})
    pobs = [env.reset(options={"episode_index": int(i)})[0] for env, i in zip(envs, idx)]
    rng = np.random.default_rng(seed)
    live = set(range(e))  # envs whose ParallelEnv episode is still running
    for t, m in enumerate(moves):
        move = (np.arange(e * 2).reshape(e, 2) + m) % 16
        send = rng.integers(0, 2, (e, 2))
        msg = rng.standard_normal((e, 2, 512)).astype(np.float32)
        for i in live:
            for j, a in enumerate(envs[i].possible_agents):
                for key, value in cobs.items():
                    np.testing.assert_array_equal(
                        value[i, j], pobs[i][a][key], err_msg=f"step {t} env {i} {a} {key}"
                    )
        live = {i for i in live if envs[i].agents}
        if not live:
            break
        cobs, crew, cterm, ctrunc, cinfo = core.step({"move": move, "send": send, "message": msg})
        for i, env in enumerate(envs):
            if i not in live:
                continue
            acts = {
                a: {"move": int(move[i, j]), "send": int(send[i, j]), "message": msg[i, j]}
                for j, a in enumerate(env.possible_agents)
                if a in env.agents
            }
            pobs[i], prew, _, _, pinfo = env.step(acts)
            for j, a in enumerate(env.possible_agents):
                if a in prew:
                    assert prew[a] == pytest.approx(float(crew[i, j]), abs=1e-6)
                    assert pinfo[a]["transmitted"] == bool(cinfo["transmitted"][i, j])


def test_naive_reference_has_the_same_semantics(corridor_world):
    """The benchmark's naive env must compute what ours computes, or its speed means nothing."""
    cfg = EnvConfig(split="val_unseen", budget=2)
    naive = NaiveCoopVLN(corridor_world, cfg)
    env = CoopVLNParallelEnv(corridor_world, split="val_unseen", budget=2, absorbing=True)
    rng = np.random.default_rng(1)
    for episode in range(6):
        nobs = naive.reset(seed=episode)
        index = next(i for i, ep in enumerate(env.core.episodes) if ep is naive.ep)
        pobs, _ = env.reset(options={"episode_index": index})
        while env.agents:
            for a in env.agents:
                for key in nobs[a]:
                    np.testing.assert_allclose(nobs[a][key], pobs[a][key], atol=1e-6, err_msg=key)
            acts = {
                a: {
                    "move": int(rng.integers(0, 16)),
                    "send": int(rng.integers(0, 2)),
                    "message": rng.standard_normal(512).astype(np.float32),
                }
                for a in env.agents
            }
            nobs, nrew, *_ = naive.step(acts)
            pobs, prew, *_ = env.step(acts)
            for a in prew:
                assert nrew[a] == pytest.approx(prew[a], abs=1e-6)
