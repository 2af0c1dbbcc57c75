"""CoopAgent on the real environment: the vectorized core and the PettingZoo ParallelEnv."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agents.agent import CoopAgent
from agents.gating import make_gate
from tests.helpers import TINY_MSG_DIM, tiny_backbone

MSG = TINY_MSG_DIM  # an env that talks to the tiny backbone carries its message width


def core(world, budget, num_envs=3, **kw):
    from coopvln_env.core import EnvConfig, VectorCoopVLN

    return VectorCoopVLN(
        world,
        num_envs=num_envs,
        config=EnvConfig(split="train", budget=budget, msg_dim=MSG, max_steps=8, **kw),
        seed=0,
    )


@pytest.mark.parametrize("budget", [0, 1, 3, None])
@pytest.mark.parametrize("obs_mode", ["features", "indices"])
def test_batched_policy_on_the_core_obeys_budget(tiny_world, budget, obs_mode) -> None:
    c = core(tiny_world, budget, obs_mode=obs_mode)
    agent = CoopAgent(
        tiny_backbone(tiny_world), make_gate("always"), feature_table=c.feature_table, record="summary"
    )
    obs, infos = c.reset(seed=0)
    agent.reset(np.ones(c.num_envs, dtype=bool))
    for _ in range(40):
        actions = agent.act(obs)
        assert actions["move"].shape == (3, 2) and actions["move"].dtype == np.int64
        assert actions["send"].shape == (3, 2)
        assert actions["message"].shape == (3, 2, MSG) and actions["message"].dtype == np.float32
        legal = np.take_along_axis(obs["move_mask"], actions["move"][..., None], -1)[..., 0]
        assert legal.all(), "a masked move was chosen"
        assert not (actions["send"] & (obs["send_mask"][..., 1] == 0)).any()
        obs, _, _, _, infos = c.step(actions)
        assert not infos["send_blocked"].any()
        if budget is not None:
            assert (infos["transmissions_used"] <= budget).all()
        if infos["reset"].any():
            agent.reset(infos["reset"])
    assert agent.records and all(np.isfinite(r.confidence).all() for r in agent.records)


def test_state_resets_only_for_the_envs_that_start(tiny_world) -> None:
    c = core(tiny_world, 0, num_envs=2)
    agent = CoopAgent(tiny_backbone(tiny_world))
    obs, _ = c.reset(seed=1)
    agent.act(obs)
    h_before = agent._state.hidden.clone()
    agent.reset(np.array([True, False]))
    res = agent.forward(obs)  # starts env 0 again, leaves env 1 alone
    h0 = agent.backbone.initial_state(2, torch.arange(2)).hidden
    assert torch.allclose(agent._state.hidden[:2], h0)
    assert torch.allclose(agent._state.hidden[2:], h_before[2:])
    assert res.step.tolist() == [0, 0, 1, 1]


def test_finished_agents_keep_their_last_state(tiny_world) -> None:
    c = core(tiny_world, None, num_envs=2)
    agent = CoopAgent(tiny_backbone(tiny_world), record="full")
    obs, _ = c.reset(seed=2)
    stop = np.full((2, 2), c.STOP)
    moves = agent.act(obs)["move"]
    obs, *_ = c.step(
        {
            "move": np.where([[True, False], [True, False]], stop, moves),
            "send": np.zeros((2, 2), int),
            "message": np.zeros((2, 2, MSG), np.float32),
        }
    )
    h_after_stop = agent._state.hidden.reshape(2, 2, -1)[:, 0].clone()
    agent.act(obs)
    assert torch.allclose(agent._state.hidden.reshape(2, 2, -1)[:, 0], h_after_stop)
    assert not agent.records[-1].active[:, 0].any()


def test_parallel_env_dict_interface(tiny_world) -> None:
    import coopvln_env

    env = coopvln_env.parallel_env(world_obj=tiny_world, budget=2, msg_dim=MSG, max_steps=8)
    agent = CoopAgent(tiny_backbone(tiny_world), make_gate("always"))
    for episode in range(2):
        observations, infos = env.reset(seed=episode)
        agent.reset()
        sent = {a: 0 for a in env.possible_agents}
        steps = 0
        while env.agents:
            actions = agent.act(observations)
            assert set(actions) == set(observations)
            for a, act in actions.items():
                space = env.action_space(a)
                assert space["move"].contains(np.int64(act["move"])) and space["send"].contains(
                    np.int64(act["send"])
                )
                assert space["message"].contains(act["message"])
                assert observations[a]["move_mask"][act["move"]] == 1
                sent[a] += act["send"]
            observations, rewards, terms, truncs, infos = env.step(actions)
            steps += 1
            assert steps <= 8
        assert all(v <= 2 for v in sent.values())


def test_sampling_is_seeded_and_greedy_is_deterministic(tiny_world) -> None:

    def run(greedy: bool, seed: int) -> list[np.ndarray]:
        c = core(tiny_world, 0, num_envs=2)
        agent = CoopAgent(tiny_backbone(tiny_world), greedy=greedy, seed=seed)
        obs, _ = c.reset(seed=0)
        out = []
        for _ in range(6):
            a = agent.act(obs)
            out.append(a["move"])
            obs, *_ = c.step(a)
        return out

    assert all(np.array_equal(a, b) for a, b in zip(run(False, 5), run(False, 5)))
    assert all(np.array_equal(a, b) for a, b in zip(run(True, 1), run(True, 2)))


def test_counterfactual_pass_is_the_forward_pass_with_that_inbox(tiny_world) -> None:
    """The label's second pass: the same state and observation, only the inbox differs."""
    c = core(tiny_world, None, num_envs=2)
    agent = CoopAgent(tiny_backbone(tiny_world), make_gate("always"), feature_table=c.feature_table)
    obs, _ = c.reset(seed=3)
    obs, *_ = c.step(agent.act(obs))  # everyone sent: every inbox holds the partner's message
    assert obs["message_from"].all()
    silent = dict(obs, message=np.zeros_like(obs["message"]), message_from=np.zeros_like(obs["message_from"]))
    state = agent._state.hidden.clone()
    heard, alone = agent.forward(obs), agent.forward(silent)
    again = agent.counterfactual(alone, heard.inputs.message, heard.inputs.message_arrived)
    assert torch.equal(again.logits, heard.output.logits) and torch.equal(again.hidden, heard.output.hidden)
    assert not torch.equal(heard.output.hidden, alone.output.hidden)  # the message matters here
    back = agent.counterfactual(heard, alone.inputs.message, alone.inputs.message_arrived)
    assert torch.equal(back.logits, alone.output.logits)
    assert torch.equal(agent._state.hidden, state)  # nothing carried


@pytest.mark.parametrize("finished_can_send", [False, True])
def test_a_finished_scout_keeps_sending_only_when_the_env_lets_it(tiny_world, finished_can_send) -> None:
    c = core(tiny_world, 3, num_envs=2, finished_can_send=finished_can_send)
    agent = CoopAgent(
        tiny_backbone(tiny_world), make_gate("always"), feature_table=c.feature_table, record="summary"
    )
    obs, _ = c.reset(seed=4)
    agent.act(obs)
    first_move = obs["move_mask"][..., :-1].argmax(-1)  # a legal move, so agent_1 keeps going
    stop = np.array([[True, False], [True, False]])
    obs, _, _, _, infos = c.step(
        {
            "move": np.where(stop, c.STOP, first_move),
            "send": np.zeros((2, 2), int),
            "message": np.zeros((2, 2, MSG), np.float32),
        }
    )
    h_scout = agent._state.hidden.reshape(2, 2, -1)[:, 0].clone()
    assert (obs["send_mask"][:, 0, 1] == finished_can_send).all()
    actions = agent.act(obs)
    obs, _, _, _, infos = c.step(actions)
    assert actions["send"][:, 0].tolist() == [int(finished_can_send)] * 2  # the gate decided for it
    assert actions["send"][:, 1].tolist() == [1, 1]
    assert infos["transmitted"][:, 0].tolist() == [finished_can_send] * 2
    assert obs["message_from"][:, 1].all() == finished_can_send  # agent_1 hears the scout
    rec = agent.records[-1]
    assert not rec.active[:, 0].any() and rec.eligible[:, 0].tolist() == [finished_can_send] * 2
    assert torch.equal(agent._state.hidden.reshape(2, 2, -1)[:, 0], h_scout)  # its state stays frozen


def test_gate_inputs_flag_finished_senders_and_the_mlp_reads_the_flag() -> None:
    import dataclasses

    from agents.agent import finished_senders
    from agents.gating import GateInputs, GateMLP, LearnedGate

    active = torch.tensor([True, False, False])
    result = type("R", (), {"active": active, "send_mask": torch.tensor([[1, 1], [1, 1], [1, 0]]).bool()})
    assert finished_senders(result).tolist() == [False, True, False]
    inputs = GateInputs(
        send_mask=result.send_mask,
        budget_left=torch.ones(3),
        step=torch.zeros(3, dtype=torch.long),
        active=active,
        finished=finished_senders(result),
    )
    assert inputs.flat().may_send().tolist() == [True, True, False]
    plain = GateMLP(4, 8)
    assert plain.net[0].in_features == 5 and GateMLP(4, 8, finished_input=True).net[0].in_features == 6
    mlp = GateMLP(4, 8, finished_input=True)
    h, b = torch.randn(3, 4), torch.ones(3)
    assert not torch.equal(
        mlp(h, b, torch.ones(3, dtype=torch.bool)), mlp(h, b, torch.zeros(3, dtype=torch.bool))
    )
    assert torch.equal(mlp(h, b), mlp(h, b, torch.zeros(3)))  # no flag given: not finished
    p = LearnedGate(mlp).probability(dataclasses.replace(inputs, hidden=h))
    assert torch.allclose(p, torch.sigmoid(mlp(h, b, finished_senders(result))))
    for trained in (plain, mlp):
        again = GateMLP.from_state_dict(trained.state_dict(), 4, 8)
        assert again.finished_input == trained.finished_input
        assert torch.equal(again(h, b), trained(h, b))
