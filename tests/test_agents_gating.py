"""Every gate obeys the budget and the send mask; the heuristics fire where they say; REINFORCE."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.gating import (
    GATE_NAMES,
    EntropyGate,
    GateInputs,
    GateMLP,
    GuideOnlyGate,
    LateGate,
    RandomGate,
    ReinforceGate,
    TalkHead,
    discounted_returns,
    guide_agents,
    make_gate,
    reinforce_loss,
)

H, K = 8, 15


def build(name: str, budget: int | None, seed: int = 0):
    torch.manual_seed(seed)  # fresh learned/reinforce gates: any weights will do
    return make_gate(
        name, hidden_dim=H, rate=0.5, threshold=0.5, budget=budget, max_steps=10, seed=seed, greedy=False
    )


def random_inputs(
    rng: np.random.Generator, shape: tuple[int, ...], send_bit: np.ndarray, step: int | np.ndarray
) -> GateInputs:
    logits = rng.normal(size=shape + (K + 1,)) * 3
    legal = rng.random(shape + (K + 1,)) < 0.4
    legal[..., K] = True
    logits = np.where(legal, logits, -1e9).astype(np.float32)
    return GateInputs(
        send_mask=np.stack([np.ones(shape, np.int8), send_bit.astype(np.int8)], axis=-1),
        budget_left=rng.random(shape).astype(np.float32),
        step=np.broadcast_to(np.asarray(step), shape).copy(),
        hidden=rng.normal(size=shape + (H,)).astype(np.float32) * 5,
        logits=logits,
        active=rng.random(shape) < 0.8,
    )


@settings(max_examples=40, deadline=None)
@given(
    name=st.sampled_from(GATE_NAMES),
    e=st.integers(1, 5),
    n=st.integers(1, 4),
    seed=st.integers(0, 2**16),
)
def test_never_sends_against_the_send_mask(name: str, e: int, n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    send_bit = rng.random((e, n)) < 0.5
    inp = random_inputs(rng, (e, n), send_bit, rng.integers(0, 12, (e, n)))
    gate = build(name, budget=3, seed=seed)
    send = gate(inp).numpy()
    assert send.shape == (e, n)
    assert set(np.unique(send)) <= {0, 1}
    assert not (send & ~send_bit).any(), "sent with send_mask[1] == 0"
    assert not (send & ~inp.active).any(), "sent for a finished agent"


@settings(max_examples=30, deadline=None)
@given(
    name=st.sampled_from(GATE_NAMES),
    budget=st.one_of(st.none(), st.integers(0, 5)),
    e=st.integers(1, 4),
    steps=st.integers(1, 25),
    seed=st.integers(0, 2**16),
)
def test_budget_holds_over_an_episode(name: str, budget: int | None, e: int, steps: int, seed: int) -> None:
    """Drive a gate for a whole episode with the send mask an env would give: sends <= B."""
    rng = np.random.default_rng(seed)
    n = 2
    gate = build(name, budget=budget, seed=seed)
    gate.reset(np.ones(e, dtype=bool))
    used = np.zeros((e, n), dtype=np.int64)
    for t in range(steps):
        left = np.ones((e, n), bool) if budget is None else used < budget
        send = gate(random_inputs(rng, (e, n), left, t)).numpy()
        assert not (send & ~left).any()
        used += send
    if budget is not None:
        assert (used <= budget).all()


def test_always_and_none() -> None:
    rng = np.random.default_rng(0)
    ones = np.ones((3, 2), bool)
    inp = random_inputs(rng, (3, 2), ones, 0)
    inp.active = ones
    assert make_gate("always")(inp).all()
    assert not make_gate("none")(inp).any()


def test_random_gate_rate_and_seed() -> None:
    rng = np.random.default_rng(1)
    inp = random_inputs(rng, (200, 2), np.ones((200, 2), bool), 0)
    inp.active = np.ones((200, 2), bool)
    a = np.stack([RandomGate(0.3, seed=5)(inp).numpy() for _ in range(20)])
    assert abs(a.mean() - 0.3) < 0.03
    g1, g2 = RandomGate(0.3, seed=7), RandomGate(0.3, seed=7)
    assert np.array_equal(g1(inp).numpy(), g2(inp).numpy())
    with pytest.raises(ValueError):
        RandomGate(1.5)
    with pytest.raises(ValueError, match="rate"):
        make_gate("random")


def test_random_gate_per_agent_rates() -> None:
    """One rate per agent: agent k of every env fires at rate[k] (rows are agent-minor)."""
    rng = np.random.default_rng(2)
    e, n = 500, 3
    inp = random_inputs(rng, (e, n), np.ones((e, n), bool), 0)
    inp.active = np.ones((e, n), bool)
    gate = RandomGate((0.0, 0.25, 1.0), seed=3)
    send = np.stack([gate(inp).numpy() for _ in range(4)])  # (4, E, N)
    assert not send[..., 0].any() and send[..., 2].all()
    assert abs(send[..., 1].mean() - 0.25) < 0.03
    flat = inp.flat()  # the flat form CoopAgent hands a gate: B = E*N
    assert gate(flat).reshape(e, n)[:, 0].sum() == 0
    assert gate.probability(flat).reshape(e, n)[0].tolist() == [0.0, 0.25, 1.0]
    assert RandomGate(0.25).probability(flat).unique().tolist() == [0.25]
    assert gate.spec()["rate"] == [0.0, 0.25, 1.0]
    with pytest.raises(ValueError, match="one per agent"):
        RandomGate((0.5, 1.5))
    assert make_gate("random@team", rate=0.3).rate == 0.3  # the same gate, the team's one rate


def test_guide_agents_follow_the_variant() -> None:
    assert guide_agents("all", 3) == (0, 1, 2)  # every agent informed: guide-only is always
    assert guide_agents("leader", 3) == (0,)
    assert guide_agents("split", 2) == (1,)  # the goal sentences (docs/variants.md)
    assert guide_agents("none", 2) == ()
    with pytest.raises(ValueError, match="instruction_access"):
        guide_agents("some", 2)


@pytest.mark.parametrize("access", ["all", "leader", "split", "none"])
def test_guide_only_sends_from_the_guides_only(access: str) -> None:
    rng = np.random.default_rng(4)
    e, n = 6, 2
    send_bit = rng.random((e, n)) < 0.7
    inp = random_inputs(rng, (e, n), send_bit, 0)
    gate = make_gate("guide-only", instruction_access=access, num_agents=n)
    assert isinstance(gate, GuideOnlyGate)
    send = gate(inp).numpy().astype(bool)
    guide = np.zeros(n, bool)
    guide[list(guide_agents(access, n))] = True
    # Guides send exactly where they may (``always`` for them), the others never.
    assert np.array_equal(send, send_bit & inp.active & guide[None, :])
    assert np.array_equal(gate(inp.flat()).numpy().reshape(e, n).astype(bool), send)


def test_entropy_gate_fires_at_high_entropy_after_calibration() -> None:
    gate = EntropyGate()
    ent = np.linspace(0.0, 2.0, 1001)
    thr = gate.calibrate(ent, rate=0.1)
    assert thr == pytest.approx(1.8, abs=1e-6)
    # One row certain (entropy ~0), one uniform over 8 moves (entropy log 8 ~ 2.08).
    logits = torch.full((2, K + 1), -1e9)
    logits[0, 0], logits[0, K] = 20.0, 0.0
    logits[1, :7] = 0.0
    logits[1, K] = 0.0
    inp = GateInputs(
        send_mask=np.ones((2, 2), np.int8), budget_left=np.ones(2), step=np.zeros(2), logits=logits
    )
    assert gate(inp).tolist() == [0, 1]
    assert gate.calibrate(ent, 0.0) == math.inf


def test_late_gate_window_and_stop() -> None:
    gate = LateGate(max_steps=20, budget=3, stop_index=K)
    logits = torch.zeros(4, K + 1)
    logits[:, 0] = 5.0  # argmax: a move
    logits[3, K] = 10.0  # argmax: STOP
    inp = GateInputs(
        send_mask=np.ones((4, 2), np.int8),
        budget_left=np.ones(4),
        step=np.array([0, 16, 17, 2]),
        logits=logits,
    )
    assert gate(inp).tolist() == [0, 0, 1, 1]
    unlimited = LateGate(max_steps=20, budget=None, unlimited_window=5, stop_index=K)
    assert unlimited.window == 5


def test_learned_gate_threshold() -> None:
    mlp = GateMLP(H, 4)
    with torch.no_grad():
        for p in mlp.parameters():
            p.zero_()
        mlp.net[-1].bias.fill_(math.log(0.45 / 0.55))  # p = 0.45 everywhere
    inp = GateInputs(
        send_mask=np.ones((3, 2), np.int8), budget_left=np.ones(3), step=np.zeros(3), hidden=np.zeros((3, H))
    )
    assert make_gate("learned", mlp=mlp, tau=0.4)(inp).tolist() == [1, 1, 1]
    assert make_gate("learned", mlp=mlp, tau=0.5)(inp).tolist() == [0, 0, 0]


def test_reinforce_talk_is_masked_without_budget() -> None:
    head = TalkHead(H)
    with torch.no_grad():
        head.gate.bias.copy_(torch.tensor([-10.0, 10.0]))  # would always talk
    gate = ReinforceGate(head, greedy=False, seed=0)
    send_mask = np.array([[1, 0], [1, 1]] * 50, np.int8)
    x = GateInputs(
        send_mask=send_mask, budget_left=np.zeros(100), step=np.zeros(100), hidden=np.zeros((100, H))
    ).flat()
    s = gate.sample(x)
    assert (s.send[0::2] == 0).all() and (s.send[1::2] == 1).all()
    assert torch.allclose(s.log_prob[0::2], torch.zeros(50), atol=1e-6)  # silent was certain


def test_reinforce_gradient_sign() -> None:
    """Positive advantage raises log pi of the taken gate action; negative lowers it."""
    for advantage_sign in (+1.0, -1.0):
        torch.manual_seed(0)
        head = TalkHead(H)
        with torch.no_grad():
            head.value.weight.zero_()
            head.value.bias.zero_()  # V = 0, so A = R
        h = torch.randn(16, H)
        allowed = torch.ones(16, dtype=torch.bool)
        logp, value = head(h, allowed)
        taken = torch.ones(16, dtype=torch.long)  # the agent talked
        chosen = logp.gather(1, taken[:, None]).squeeze(1)
        returns = torch.full((16,), advantage_sign)
        loss, stats = reinforce_loss(chosen, value, returns, torch.ones(16, dtype=torch.bool))
        loss.backward()
        opt = torch.optim.SGD(head.parameters(), lr=0.5)
        before = chosen.detach().mean()
        opt.step()
        after_logp, _ = head(h, allowed)
        after = after_logp[:, 1].mean()
        assert (after - before).sign() == advantage_sign
        assert stats["advantage"] == pytest.approx(advantage_sign)
        # The value term pulls V towards R.
        assert head.value.bias.grad.sign() == -advantage_sign


def test_discounted_returns() -> None:
    r = torch.tensor([[1.0], [0.0], [2.0], [5.0]])
    valid = torch.tensor([[True], [True], [True], [False]])
    assert discounted_returns(r, valid).squeeze(1).tolist() == [3.0, 2.0, 2.0, 0.0]
    assert discounted_returns(r, valid, gamma=0.5).squeeze(1).tolist() == [1.5, 1.0, 2.0, 0.0]


def test_make_gate_errors() -> None:
    with pytest.raises(ValueError, match="unknown gate"):
        make_gate("sometimes")
    with pytest.raises(ValueError, match=r"unknown make_gate \['colour'\]"):
        make_gate("none", colour="red")
    with pytest.raises(ValueError, match="hidden_dim"):
        make_gate("learned")


def test_a_registered_gate_is_built_by_name_everywhere() -> None:
    """Adding a gate is one class plus one registry line; make_gate and gate_names then know it."""
    from agents.gating import GATE_BUILDERS, Gate, gate_names, register_gate

    class EveryOtherStep(Gate):
        name = "every-other"

        def _decide(self, x: GateInputs) -> torch.Tensor:
            return (x.step % 2 == 0).long()

    register_gate("every-other")(lambda ctx: EveryOtherStep())
    try:
        assert "every-other" in gate_names()
        inp = GateInputs(
            send_mask=np.ones((4, 2), np.int8), budget_left=np.ones(4, np.float32), step=np.arange(4)
        )
        assert make_gate("every-other")(inp).tolist() == [1, 0, 1, 0]
        with pytest.raises(ValueError, match="registered already"):
            register_gate("every-other")(lambda ctx: EveryOtherStep())
    finally:
        del GATE_BUILDERS["every-other"]
