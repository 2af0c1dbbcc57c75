"""The agents under talk rounds (``EnvConfig.talk_rounds``) and addressed messages (``addressing``).

A talking agent is active (its mask holds only K, like a finished agent's), sends through its gate,
moves K (the no-op) and runs its GRU; its partner's first-move observation holds the message.
Phases 1 and 2 run with talk rounds; the labels and the records index talk rounds apart. With
``addressing="direct"`` the attention aggregation masks absent rows, the torch delivery routes by
each sender's ``to``, and the agent's actions carry ``to``.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agents.agent import CoopAgent
from agents.gating import AlwaysGate, make_gate
from agents.gating.base import GateInputs
from agents.models.backbone import KIND_START, StepInputs
from agents.training.labels import hindsight_labels
from agents.training.rollout import deliver_messages, deliver_rows
from tests.helpers import TINY_MSG_DIM, tiny_backbone, tiny_train_config

MSG = TINY_MSG_DIM


def core(world, num_envs=2, **kw):
    from coopvln_env.core import EnvConfig, VectorCoopVLN

    options = dict(split="train", budget=None, msg_dim=MSG, max_steps=6) | kw
    return VectorCoopVLN(world, num_envs=num_envs, config=EnvConfig(**options), seed=0)


# ----------------------------------------------------------------------------- the agent
def test_a_talk_round_is_not_finished_and_its_message_reaches_the_first_move(tiny_world) -> None:
    c = core(tiny_world, talk_rounds=1)
    agent = CoopAgent(tiny_backbone(tiny_world), AlwaysGate(), record="summary")
    obs, info = c.reset(seed=0)
    agent.observe(info)
    assert obs["talk_round"].all() and (obs["move_mask"][..., :-1] == 0).all()
    h0 = agent.backbone.initial_state(4, torch.arange(2).repeat(2)).hidden
    actions = agent.act(obs)
    assert (actions["move"] == c.STOP).all(), "the talk round's move is the no-op K"
    assert actions["send"].all(), "the gate decides in a talk round: always sends"
    talk_msg = actions["message"].copy()
    assert not agent._done.any(), "a talk round is not read as finished"
    assert (agent._state.prev_kind == KIND_START).all(), "the first move still follows 'start'"
    assert not torch.allclose(agent._state.hidden, h0), "the GRU runs in the talk round"
    obs, _, _, _, info = c.step(actions)
    agent.observe(info)
    assert info["transmitted"].all() and (info["step"] == 0).all() and info["active"].all()
    assert not obs["talk_round"].any()
    # agent_1's first-move observation holds agent_0's talk-round message, and vice versa
    np.testing.assert_array_equal(obs["message"][:, 1], talk_msg[:, 0])
    np.testing.assert_array_equal(obs["message"][:, 0], talk_msg[:, 1])
    actions = agent.act(obs)
    legal = np.take_along_axis(obs["move_mask"], actions["move"][..., None], -1)[..., 0]
    assert legal.all()
    first, second = agent.records[:2]
    assert first.talk_round.all() and not second.talk_round.any()
    assert (first.step == 0).all() and (second.step == 0).all(), "talk rounds and moves each from 0"
    assert first.active.all() and first.eligible.all()


def test_the_late_gate_does_not_fire_in_a_talk_round() -> None:
    gate = make_gate("late", budget=3, max_steps=6)
    k = 15
    inputs = GateInputs(
        send_mask=np.ones((2, 2), bool),
        budget_left=np.ones(2, np.float32),
        step=np.zeros(2, np.int64),
        moves=np.full(2, k),
        active=np.ones(2, bool),
        talk_round=np.array([True, False]),
    )
    assert gate(inputs).tolist() == [0, 1], "the no-op K of a talk round is no STOP"


def test_without_talk_rounds_nothing_changes(tiny_world) -> None:
    """The same env and agent without talk rounds: no flag in the records or the results."""
    c = core(tiny_world)
    agent = CoopAgent(tiny_backbone(tiny_world), AlwaysGate(), record="summary")
    obs, _ = c.reset(seed=0)
    res = agent.forward(obs)
    assert res.talk_round is None and not res.talking.any()
    agent.act(obs)
    assert agent.records[0].talk_round is None


# ----------------------------------------------------------------------------- labels
def test_talk_round_rows_are_labelled_by_the_sender_rule_on_the_first_move() -> None:
    k = 15
    # T = 3 (one talk round, two moves), E = 1, N = 2; agent_0 right at its first move, agent_1 wrong
    teacher = np.array([[[k, k]], [[1, 2]], [[k, k]]])
    predicted = np.array([[[k, k]], [[1, 3]], [[k, k]]])
    active = np.ones((3, 1, 2), bool)
    talk = np.zeros((3, 1, 2), bool)
    talk[0] = True
    for rule in ("paper", "sender"):
        y, valid = hindsight_labels(predicted, teacher, active, rule=rule, talk=talk)
        assert y[0, 0].tolist() == [1, 0], rule  # agent_0 will know, agent_1 will not
        assert valid[0, 0].all()
    y_paper, _ = hindsight_labels(predicted, teacher, active, rule="paper", talk=talk)
    assert y_paper[1, 0].tolist() == [0, 1], "move steps keep their labels (row 1 is the first move)"
    y0, _ = hindsight_labels(predicted, teacher, active, rule="paper")
    assert y0[0, 0].tolist() == [0, 0], "without the talk flag the talk row has nothing to be wrong about"


# ----------------------------------------------------------------------------- training and evaluation
def test_phases_1_and_2_run_with_talk_rounds_and_eval_indexes_them_apart(tiny_world, tmp_path) -> None:
    from agents.evaluation import evaluate_run
    from agents.training import train

    cfg = tiny_train_config(talk_rounds=1, phase1_messages="always", message_grad=True, label_rule="sender")
    run_dir = train(tiny_world, cfg, tmp_path / "run", progress=False)
    labels = __import__("json").loads((run_dir / "summary.json").read_text())["gate"]["labels"]
    assert labels["valid"] > 0
    out = evaluate_run(tiny_world, run_dir, "always", None, split="val_unseen", num_envs=3, max_episodes=4)
    steps = out["steps"]
    talk_send = np.array(steps["talk_send"])
    assert talk_send.shape == (4, 1, 2) and talk_send.all(), "always sends in the talk round"
    assert np.array(steps["active"])[:, 0].all(), "move 0 is the first move"
    gate = out["gate"]
    assert gate["talk_sends"] == 8 and gate["talk_rate_per_round"] == [1.0]
    assert gate["sends"] == out["messages"]["total"], "sends count the talk rounds too"


def test_counterfactual_labels_run_with_talk_rounds(tiny_world, tmp_path) -> None:
    from agents.training import train

    cfg = tiny_train_config(talk_rounds=1, label_rule="counterfactual")
    run_dir = train(tiny_world, cfg, tmp_path / "run", phases=(1, 2), progress=False)
    assert (run_dir / "summary.json").exists()


def test_step_table_indexes_talk_rounds_apart(tiny_world) -> None:
    from agents.evaluation.records import step_table
    from coopvln_env.closed_loop import evaluate_policy

    agent = CoopAgent(tiny_backbone(tiny_world), make_gate("random", rate=0.5, seed=1), record="summary")
    result = evaluate_policy(
        tiny_world,
        agent,
        split="val_unseen",
        budget=2,
        num_envs=3,
        max_episodes=3,
        msg_dim=MSG,
        talk_rounds=2,
    )
    labels = [(r.episode_index, r.instr_id, r.sent_steps) for r in result.records]
    steps = step_table(agent.records, labels, 2, 20, talk_rounds=2)  # checks every send against the env's
    assert steps["talk_send"].shape == (3, 2, 2)
    for i, r in enumerate(result.records):
        for k in range(2):
            talk = [t for t in r.sent_steps[k] if t < 2]
            moves = [t - 2 for t in r.sent_steps[k] if t >= 2]
            assert np.flatnonzero(steps["talk_send"][i, :, k]).tolist() == talk
            assert np.flatnonzero(steps["send"][i, :, k]).tolist() == moves
    assert steps["active"][:, 0].all()


# ----------------------------------------------------------------------------- addressed messages
def test_attention_over_an_inbox_with_one_arrived_row_is_that_row(tiny_world) -> None:
    model = tiny_backbone(tiny_world, message_aggregation="attention")
    b, m = 3, MSG
    rows = torch.randn(b, 2, m)
    arrived = torch.tensor([[True, False], [False, True], [False, False]])
    rows = rows * arrived[..., None]
    inputs = StepInputs(
        view=torch.zeros(b, 1),
        candidates=torch.zeros(b, 1, 1),
        candidate_angles=torch.zeros(b, 1, 4),
        move_mask=torch.ones(b, 2, dtype=torch.bool),
        message=rows.mean(dim=1),
        message_arrived=arrived.any(dim=1),
        messages=rows,
        messages_from=arrived,
    )
    hidden = torch.randn(b, model.config.hidden_dim)
    agg = model.aggregate_messages(inputs, hidden)
    assert torch.equal(agg[0], rows[0, 0]) and torch.equal(agg[1], rows[1, 1])
    assert torch.equal(agg[2], torch.zeros(m)), "nothing arrived: zeros"
    # two arrived rows: a convex combination with weights from the receiver's query
    both = torch.ones(b, 2, dtype=torch.bool)
    full = torch.randn(b, 2, m)
    inputs.messages, inputs.messages_from = full, both
    mixed = model.aggregate_messages(inputs, hidden)
    other = model.aggregate_messages(inputs, torch.randn(b, model.config.hidden_dim))
    assert not torch.allclose(mixed, other), "the weights depend on the receiver's state"


def test_deliver_messages_under_direct_reaches_only_the_recipients() -> None:
    e, n, m = 2, 3, 4
    context = torch.randn(e * n, m, requires_grad=True)
    sent = np.array([[True, False, True], [False, True, False]])
    to = torch.zeros(e, n, n)
    to[0, 0, 1] = 1  # env 0: agent_0 -> agent_1 only
    to[0, 2, :] = 1  # agent_2 -> everyone
    to[1, 1, 2] = 1  # env 1: agent_1 -> agent_2 only
    inbox = deliver_messages(context, sent, to.reshape(e * n, n)).reshape(e, n, m)
    c = context.detach().reshape(e, n, m)
    torch.testing.assert_close(inbox[0, 0], c[0, 2])
    torch.testing.assert_close(inbox[0, 1], (c[0, 0] + c[0, 2]) / 2)
    torch.testing.assert_close(inbox[0, 2], torch.zeros(m))
    torch.testing.assert_close(inbox[1, 0], torch.zeros(m))
    torch.testing.assert_close(inbox[1, 2], c[1, 1])
    rows = deliver_rows(context, sent, to.reshape(e * n, n)).reshape(e, n, n - 1, m)
    torch.testing.assert_close(rows[0, 1, 0], c[0, 0])  # agent_1's partners: [agent_0, agent_2]
    torch.testing.assert_close(rows[0, 1, 1], c[0, 2])
    torch.testing.assert_close(rows[0, 0], torch.stack([torch.zeros(m), c[0, 2]]))
    # broadcast is the default
    torch.testing.assert_close(
        deliver_messages(context, sent), deliver_messages(context, sent, torch.ones(e * n, n))
    )


@pytest.mark.parametrize("address_head", [False, True])
def test_the_agent_addresses_its_messages_and_matches_the_envs_inbox(tiny_world, address_head) -> None:
    c = core(tiny_world, num_agents=3, addressing="direct")
    backbone = tiny_backbone(tiny_world, message_aggregation="attention", address_head=address_head)
    agent = CoopAgent(backbone, AlwaysGate())
    obs, _ = c.reset(seed=0)
    for _ in range(3):
        step = agent.decide(obs)
        agent.advance(step.result, step.moves, step.sends)
        actions = agent.messages(step.result, step.sends.numpy().reshape(2, 3))
        to = (step.to.detach() > 0.5).numpy().reshape(2, 3, 3).astype(np.int8)
        if not address_head:
            assert to.all(), "without an address head every message is a broadcast"
        move = step.moves.numpy().reshape(2, 3)
        obs, _, _, _, info = c.step(
            {"move": move, "send": step.sends.numpy().reshape(2, 3), "message": actions, "to": to}
        )
        rows = deliver_rows(torch.as_tensor(actions).reshape(6, -1), info["transmitted"], step.to.detach())
        np.testing.assert_allclose(rows.reshape(obs["messages"].shape).numpy(), obs["messages"], atol=1e-6)
    assert set(agent.act(obs)) >= {"move", "send", "message", "to"}


def test_attention_needs_the_per_partner_inbox_for_n_above_2(tiny_world) -> None:
    from coopvln_env.errors import ConfigError

    c = core(tiny_world, num_agents=3)
    agent = CoopAgent(tiny_backbone(tiny_world, message_aggregation="attention"))
    obs, _ = c.reset(seed=0)
    with pytest.raises(ConfigError, match="addressing='direct'"):
        agent.act(obs)


def test_the_address_head_is_trained_end_to_end(tiny_world) -> None:
    """A receiver's loss reaches the sender's address head through the straight-through ``to``."""
    c = core(tiny_world, num_agents=3, addressing="direct")
    backbone = tiny_backbone(tiny_world, message_aggregation="attention", address_head=True)
    agent = CoopAgent(backbone, AlwaysGate())
    obs, _ = c.reset(seed=0)
    step = agent.decide(obs)
    sent = np.ones((2, 3), bool)
    rows = deliver_rows(step.result.output.outgoing, sent, step.to)
    inbox = deliver_messages(step.result.output.outgoing, sent, step.to)
    agent.advance(step.result, step.moves, step.sends)
    obs, _, _, _, _ = c.step(
        {
            "move": step.moves.numpy().reshape(2, 3),
            "send": sent.astype(np.int64),
            "message": step.result.output.outgoing.detach().numpy().reshape(2, 3, -1),
            "to": np.ones((2, 3, 3), np.int8),
        }
    )
    nxt = agent.forward(obs, message=inbox, messages=rows)
    nxt.output.logits.logsumexp(dim=-1).sum().backward()
    grad = backbone.address_net[0].weight.grad
    assert grad is not None and grad.abs().sum() > 0
