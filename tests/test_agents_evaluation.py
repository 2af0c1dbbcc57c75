"""Evaluation records labelled at the source, message controls, the open-loop protocol, analyses."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from scipy import stats as sps

from agents import analysis
from agents.agent import CoopAgent, MessageControl
from agents.evaluation import evaluate_run, step_table
from agents.evaluation.matching import match_rates
from agents.evaluation.open_loop import open_loop_batch, open_loop_summary
from agents.gating import make_gate
from agents.gating.base import Gate
from agents.gating.heuristics import NoneGate
from coopvln_env.errors import ConfigError, MetricsInputError
from tests.helpers import TINY_MSG_DIM, tiny_backbone

SPLIT = "val_unseen"
MSG = TINY_MSG_DIM  # an env that talks to the tiny backbone carries its message width


@pytest.fixture
def evaluate(tiny_world, tiny_run):
    """``evaluate(policy, budget=2, **kw)``: the shared tiny run (tests/conftest.py) on val_unseen."""

    def run(policy: str, budget=2, **kw):
        return evaluate_run(tiny_world, tiny_run, policy, budget, SPLIT, num_envs=4, **kw)

    return run


def assert_no_comm_alignment_is_zero(none_a: dict, none_b: dict) -> None:
    """Two independent ``none`` evaluations: no message at all, and Delta exactly 0 at every step."""
    for res in (none_a, none_b):
        assert res["messages"]["total"] == 0 and res["gate"]["sends"] == 0
        assert not np.asarray(res["steps"]["send"], dtype=bool).any()
    al = analysis.hidden_state_alignment(none_a, none_b)
    assert al["delta"] and all(d == 0.0 for d in al["delta"]), al["delta"]
    assert al["total"] == 0.0


# ------------------------------------------------------------------ Delta(none) = 0
def test_delta_of_none_is_exactly_zero_against_an_independent_run(evaluate) -> None:
    """``none`` against another gate whose every send the budget forbids (``always`` at B = 0).

    The two runs share nothing but the weights: if a forbidden send still reached the partner,
    or anything else than messages differed between the runs, h(t) and so Delta would move.
    """
    none, silenced = evaluate("none"), evaluate("always", budget=0)
    assert silenced["policy"] == "always" and silenced["budget"] == 0
    assert_no_comm_alignment_is_zero(none, silenced)
    assert silenced["steps"]["cosine"] == none["steps"]["cosine"]
    assert silenced["per_episode"] == none["per_episode"]
    json.dumps(none, allow_nan=False)  # strict JSON: NaN is written as None


def test_a_none_gate_that_sends_is_detected(evaluate, monkeypatch) -> None:
    real = evaluate("none")
    monkeypatch.setattr(NoneGate, "_decide", lambda self, x: torch.ones_like(x.step))
    mutant = evaluate("none")
    assert mutant["messages"]["total"] > 0
    assert analysis.hidden_state_alignment(mutant, real)["total"] != 0.0  # messages move h(t)
    with pytest.raises(AssertionError):
        assert_no_comm_alignment_is_zero(real, mutant)


# ------------------------------------------------------------------ controls
def test_controls_keep_the_sends_and_change_the_contents(evaluate) -> None:
    real = evaluate("always")
    assert real["messages"]["total"] > 0
    for control in ("shuffled", "noise"):
        res = evaluate("always", message_control=control)
        assert res["message_control"] == control
        assert res["steps"]["send"] == real["steps"]["send"]
        assert res["messages"] == real["messages"]
        assert [r["agents"]["agent_0"]["messages"] for r in res["per_episode"]] == [
            r["agents"]["agent_0"]["messages"] for r in real["per_episode"]
        ]
        # Step 0 is identical (nothing delivered yet); after the first delivery h(t) differs.
        cos_real, cos_ctrl = (np.array(r["steps"]["cosine"], dtype=float) for r in (real, res))
        assert np.array_equal(cos_real[:, 0], cos_ctrl[:, 0])
        assert not np.allclose(np.nan_to_num(cos_real[:, 1:]), np.nan_to_num(cos_ctrl[:, 1:]))


def test_shuffled_messages_come_from_other_episodes_and_noise_matches_the_scale() -> None:
    rng = np.random.default_rng(0)
    msgs = rng.normal(3.0, 2.0, size=(3, 2, 4)).astype(np.float32)
    sends = np.array([[1, 0], [0, 1], [1, 1]])
    active = np.ones((3, 2), dtype=bool)
    episodes = np.array([10, 11, 12])
    out = MessageControl("shuffled", seed=1).apply(msgs, sends, active, episodes)
    assert np.array_equal(out[sends == 0], msgs[sends == 0])  # unsent slots untouched
    for e, a in zip(*np.nonzero(sends)):
        source = [(i, j) for i in range(3) for j in range(2) if np.array_equal(msgs[i, j], out[e, a])]
        assert source and all(episodes[i] != episodes[e] for i, _ in source)
    noise = MessageControl("noise", seed=1)
    big = rng.normal([0.0, 5.0], [1.0, 0.1], size=(2000, 1, 2)).astype(np.float32)
    drawn = noise.apply(big, np.ones((2000, 1)), np.ones((2000, 1), bool), np.arange(2000))
    assert not np.allclose(drawn, big)
    assert np.allclose(drawn.reshape(-1, 2).mean(axis=0), [0.0, 5.0], atol=0.1)
    assert np.allclose(drawn.reshape(-1, 2).std(axis=0), [1.0, 0.1], rtol=0.1)
    with pytest.raises(ConfigError, match="another episode"):
        MessageControl("shuffled").apply(msgs[:1], sends[:1], active[:1], episodes[:1])
    with pytest.raises(ConfigError, match="observe"):
        MessageControl("noise").apply(msgs, sends, active, np.array([-1, 0, 1]))


# ------------------------------------------------------------------ labels at the source
def test_records_carry_the_env_episode_index_when_episodes_finish_out_of_order(tiny_world) -> None:
    from coopvln_env.core import EnvConfig, VectorCoopVLN

    core = VectorCoopVLN(
        tiny_world, num_envs=3, config=EnvConfig(split="train", msg_dim=MSG, max_steps=8), seed=0
    )
    agent = CoopAgent(tiny_backbone(tiny_world), make_gate("always"), record="summary")
    obs, infos = core.reset(seed=0)
    agent.reset(np.ones(3, dtype=bool))
    agent.observe(infos)
    truth, staggered = [], False
    for _ in range(40):
        truth.append(np.asarray(infos["episode_index"]).copy())
        actions = agent.act(obs)
        obs, _, _, _, infos = core.step(actions)
        agent.observe(infos)  # resets the envs of infos["reset"] and relabels them
        assert np.array_equal(agent.records[-1].transmitted, infos["transmitted"])
        staggered |= 0 < int(np.asarray(infos["reset"]).sum()) < 3
    assert staggered, "no env restarted alone: the test would not exercise out-of-order episodes"
    for rec, expected in zip(agent.records, truth):
        assert np.array_equal(rec.episode_index, expected)


def test_padding_envs_are_recorded_once_and_rows_follow_the_episode_index(evaluate, tiny_world) -> None:
    res = evaluate("always")  # 6 episodes in batches of 4: two padding envs
    episodes = [r["episode_index"] for r in res["per_episode"]]
    assert episodes == res["steps"]["episode_index"] == list(range(len(tiny_world.episodes(SPLIT))))
    assert res["steps"]["instr_id"] == [r["instr_id"] for r in res["per_episode"]]
    sends = np.array(res["steps"]["send"], dtype=bool).sum(axis=(1, 2))
    assert sends.tolist() == [
        sum(r["agents"][a]["messages"] for a in res["agents"]) for r in res["per_episode"]
    ]


def test_unlabelled_records_are_an_error(tiny_world) -> None:
    from coopvln_env.core import EnvConfig, VectorCoopVLN

    core = VectorCoopVLN(
        tiny_world, num_envs=2, config=EnvConfig(split="train", msg_dim=MSG, max_steps=8), seed=0
    )
    agent = CoopAgent(tiny_backbone(tiny_world), record="summary")
    obs, _ = core.reset(seed=0)
    agent.act(obs)  # never told the episode
    with pytest.raises(RuntimeError, match="episode label"):
        step_table(agent.records, [(0, "a", [[], []]), (1, "b", [[], []])], 2, 8)


def test_eligibility_and_gate_probability(evaluate) -> None:
    res = evaluate("learned", budget=1)
    s = analysis.load_steps(res["steps"])
    used_before = np.cumsum(s["send"], axis=1) - s["send"]
    assert np.array_equal(s["eligible"], s["active"] & (used_before < 1))
    assert np.isfinite(s["gate_probability"][s["active"]]).all()
    assert np.isnan(s["gate_probability"][~s["active"]]).all()
    res = evaluate("always", budget=1)
    assert np.isnan(analysis.load_steps(res["steps"])["gate_probability"]).all()


# ------------------------------------------------------------------ open loop
class ScriptedAgent(CoopAgent):
    """Chooses the oracle's move except at the steps in ``wrong``, where it chooses STOP."""

    def __init__(self, *args, core, wrong=(), **kwargs):
        super().__init__(*args, **kwargs)
        self.core, self.wrong, self.t = core, set(wrong), 0

    def choose_moves(self, result, greedy=None):
        moves = self.core.oracle.teacher_moves().reshape(-1)
        if self.t in self.wrong:
            moves = np.full_like(moves, self.core.STOP)
        self.t += 1
        return torch.as_tensor(moves)


class AgentOneOnly(Gate):
    """Fires for agent_1 only (odd flat index): under open loop, agent_0 decides, so nobody sends."""

    def _decide(self, x):
        return (torch.arange(x.step.shape[0]) % 2).long()


def open_loop_on_the_corridor(world, wrong=(), gate=None):
    """Episode 0 of the corridor: agent_0 walks vp0..vp5 (5 moves + STOP), agent_1 vp2..vp5."""
    from coopvln_env.core import EnvConfig, VectorCoopVLN

    cfg = EnvConfig(split="val_unseen", budget=1, msg_dim=MSG, max_steps=10, autoreset=False)
    core = VectorCoopVLN(world, num_envs=1, config=cfg, seed=0)
    agent = ScriptedAgent(
        tiny_backbone(world), gate or make_gate("always"), core=core, wrong=wrong, record="summary"
    )
    tally = open_loop_batch(world, core, agent, np.array([0]))
    return tally, open_loop_summary(tally, agent, list(core.agents), 1, "val_unseen", 10)


def test_open_loop_scores_chosen_moves_against_the_gold_path(corridor_world) -> None:
    tally, res = open_loop_on_the_corridor(corridor_world)
    assert tally[0]["steps"].tolist() == [6, 4]
    assert res["metrics"]["agent_0"] == {"action_accuracy": 1.0, "SR_proxy": 1.0, "steps": 6.0}
    assert res["metrics"]["agent_1"] == {"action_accuracy": 1.0, "SR_proxy": 1.0, "steps": 4.0}
    # STOP chosen at step 1: the env still walks the gold path, and the choice is scored wrong.
    tally, res = open_loop_on_the_corridor(corridor_world, wrong=(1,))
    assert tally[0]["steps"].tolist() == [6, 4] and tally[0]["correct"].tolist() == [5, 3]
    assert res["metrics"]["agent_0"]["action_accuracy"] == pytest.approx(5 / 6)
    assert res["metrics"]["agent_1"]["action_accuracy"] == pytest.approx(3 / 4)
    assert res["metrics"]["agent_0"]["SR_proxy"] == res["metrics"]["agent_1"]["SR_proxy"] == 0.0
    # STOP at step 3 is agent_1's gold move (the end of its sub-path), not agent_0's.
    tally, _ = open_loop_on_the_corridor(corridor_world, wrong=(3,))
    assert tally[0]["correct"].tolist() == [5, 4]


def test_open_loop_uses_agent_0s_gate_decision_for_both(corridor_world) -> None:
    tally, res = open_loop_on_the_corridor(corridor_world)
    assert tally[0]["sent_steps"] == [[0], [0]]  # agent_0 fires at step 0: both send (budget 1)
    tally, res = open_loop_on_the_corridor(corridor_world, gate=AgentOneOnly())
    assert tally[0]["sent_steps"] == [[], []] and res["messages"]["total"] == 0


def test_open_loop_through_evaluate_run(evaluate) -> None:
    res = evaluate("random", protocol="open-loop")
    assert res["protocol"] == "open-loop" and set(res["metrics"]["agent_0"]) == {
        "action_accuracy",
        "SR_proxy",
        "steps",
    }
    s = analysis.load_steps(res["steps"])
    both = s["active"].all(axis=2)  # where both act, both send or neither does
    assert np.array_equal(s["send"][..., 0][both], s["send"][..., 1][both])
    with pytest.raises(ConfigError):
        evaluate("stop", protocol="open-loop")


# ------------------------------------------------------------------ fair baselines
def test_random_is_matched_per_agent_on_the_evaluated_split(tiny_world, tiny_run) -> None:
    """Each agent of ``random`` sends the learned gate's messages per episode, on this split."""
    for split, budget in (("train", 2), ("train", None), (SPLIT, 1)):
        learned = evaluate_run(tiny_world, tiny_run, "learned", budget, split, num_envs=4)
        rand = evaluate_run(tiny_world, tiny_run, "random", budget, split, num_envs=4)
        target = learned["messages"]["per_episode"]
        got = rand["messages"]["per_episode"]
        assert rand["matching"]["target_messages_per_episode"] == {a: target[a] for a in rand["agents"]}
        assert rand["matching"]["messages_per_episode"] == {a: got[a] for a in rand["agents"]}
        for a in rand["agents"]:
            # Within 10%, or within one message over the split where 10% is below one message.
            slack = max(0.10 * target[a], 1.0 / rand["episodes"] + 1e-9)
            assert abs(got[a] - target[a]) <= slack, (split, budget, a, got, target, rand["matching"])
        rates = rand["matching"]["rate"]
        assert np.isclose(
            np.nanmean(np.array(rand["steps"]["gate_probability"], dtype=float)[..., 0]), rates["agent_0"]
        )
        team = evaluate_run(tiny_world, tiny_run, "random@team", budget, split, num_envs=4)
        assert "matching" not in team  # the paper's one rate, from gate_stats.json


def test_matching_iterates_to_the_targets_of_a_coupled_system() -> None:
    """match_rates on a known, non-linear, coupled response: saturating, each agent's partner matters."""

    def realised(rates: tuple[float, ...]) -> np.ndarray:
        r = np.array(rates)
        return 3.0 * (1.0 - np.exp(-4.0 * r)) * (1.0 + 0.2 * r[::-1])  # budget-like saturation

    calls = []

    def measure(rates):
        calls.append(rates)
        return {"rates": rates}, realised(rates)

    target = np.array([0.4, 2.5])
    m = match_rates(measure, target, start=np.array([0.05, 0.05]), episodes=1000)
    assert np.allclose(m.realised, target, rtol=0.05) and m.rounds == len(calls) <= 8
    assert m.result == {"rates": m.rates} and m.history[-1][0] == m.rates
    # A zero target is met exactly at rate 0; an unreachable one stops at rate 1, saturated.
    m = match_rates(measure, np.array([0.0, 10.0]), start=np.array([0.3, 0.3]), episodes=1000)
    assert m.rates[0] == 0.0 and m.rates[1] == 1.0 and m.rounds < 8


def test_guide_only_sends_from_the_leader_only(tiny_world) -> None:
    """Under ``leader`` only agent_0 is informed: guide-only is ``always`` for it, silence for agent_1."""
    from coopvln_env.closed_loop import evaluate_policy

    agent = CoopAgent(
        tiny_backbone(tiny_world), make_gate("guide-only", instruction_access="leader", num_agents=2)
    )
    res = evaluate_policy(
        tiny_world,
        agent,
        split=SPLIT,
        budget=2,
        num_envs=4,
        msg_dim=MSG,
        max_steps=6,
        instruction_access="leader",
    )
    sent = np.array([[len(s) for s in r.sent_steps] for r in res.records])
    steps = np.array([r.steps for r in res.records])
    assert not sent[:, 1].any()
    assert np.array_equal(sent[:, 0], np.minimum(steps[:, 0], 2))  # at every step until B = 2 is spent


# ------------------------------------------------------------------ analyses by hand
def hand_steps() -> dict:
    """2 episodes x 4 steps x 2 agents, every number chosen by hand."""
    active = np.array(
        [[[1, 1], [1, 1], [1, 0], [0, 0]], [[1, 1], [1, 1], [1, 1], [1, 0]]], dtype=bool
    )  # fmt: skip
    send = np.zeros_like(active)
    send[0, 0, 0] = send[1, 0, 1] = send[1, 2, 0] = True
    eligible = active.copy()
    eligible[0, 1:, 0] = False  # agent_0 of episode 0 spent its budget (B = 1) at step 0
    conf = np.where(
        active,
        [[[0.9, 0.5], [0.4, 0.6], [0.3, 0.0], [0, 0]], [[0.2, 0.8], [0.7, 0.5], [0.6, 0.1], [0.5, 0]]],
        np.nan,
    )
    cos = np.array([[0.1, 0.2, 0.3, np.nan], [0.5, 0.4, 0.3, 0.2]])
    return {
        "episode_index": [0, 1],
        "instr_id": ["a", "b"],
        "active": active.tolist(),
        "running": active.any(axis=2).tolist(),
        "send": send.tolist(),
        "eligible": eligible.tolist(),
        "confidence": conf.tolist(),
        "entropy": conf.tolist(),
        "gate_probability": np.full(active.shape, np.nan).tolist(),
        "cosine": cos.tolist(),
    }


def test_firing_patterns_by_hand() -> None:
    fp = analysis.firing_patterns({"steps": hand_steps()})
    assert fp["sends"] == 3
    assert (fp["share_steps_0_2"], fp["share_steps_3_6"], fp["share_steps_7_plus"]) == (1.0, 0.0, 0.0)
    assert fp["rate_per_step"] == [0.5, 0.0, 1 / 3, 0.0]
    assert fp["gate_at"] == {"1": 0.5, "2": 0.0, "3": 1 / 3, "4": 0.0}
    assert fp["gate_at_eligible"]["3"] == 0.5  # 1 send / 2 eligible agent-steps at t = 2
    assert fp["active_per_step"] == [4, 4, 3, 1]
    assert fp["confidence_send"] == pytest.approx((0.9 + 0.8 + 0.6) / 3)
    assert fp["confidence_no_send"] == pytest.approx(
        (0.5 + 0.4 + 0.6 + 0.3 + 0.2 + 0.7 + 0.5 + 0.1 + 0.5) / 9
    )


def test_firing_rate_by_step_by_hand() -> None:
    """The one per-step firing rate: sends by active agents / active (or eligible) agent-steps."""
    send = np.array([[[1, 0], [1, 1]], [[0, 0], [1, 0]]], dtype=bool)  # (P=2, T=2, N=2)
    active = np.array([[[1, 1], [1, 0]], [[1, 1], [0, 0]]], dtype=bool)
    assert analysis.firing_rate_by_step(send, active).tolist() == [1 / 4, 1.0]  # inactive sends not counted
    assert analysis.firing_rate_by_step(send[..., 1], active[..., 1]).tolist() == [0.0, 0.0]
    eligible = active.copy()
    eligible[0, 0, 1] = False  # agent_1 of episode 0 had no budget left at t = 0
    assert analysis.firing_rate_by_step(send, active, among=eligible).tolist() == [1 / 3, 1.0]
    with pytest.raises(MetricsInputError, match="share"):
        analysis.firing_rate_by_step(send, active[:, :1])
    fp = analysis.firing_patterns({"steps": hand_steps()})
    s = analysis.load_steps(hand_steps())
    assert fp["rate_per_step"] == analysis.firing_rate_by_step(s["send"], s["active"]).tolist()


def test_confidence_at_send_against_eligible_steps_by_hand() -> None:
    c = analysis.confidence_at_send({"steps": hand_steps()})
    sent, eligible = [0.9, 0.8, 0.6], [0.5, 0.2, 0.7, 0.5, 0.1, 0.5, 0.6]  # minus 0.4, 0.3 (no budget)
    assert c["no_send_eligible"] == pytest.approx(np.mean(eligible))
    m1, m2, v1, v2 = np.mean(sent), np.mean(eligible), np.var(sent, ddof=1), np.var(eligible, ddof=1)
    t = (m1 - m2) / math.sqrt(v1 / 3 + v2 / 7)
    assert c["vs_eligible_no_send"]["t"] == pytest.approx(t) and "Welch" in c["test"]
    step0 = c["per_step"][0]
    assert (step0["step"], step0["send"], step0["no_send_eligible"]) == (
        0,
        pytest.approx(0.85),
        pytest.approx(0.35),
    )


def test_active_agents_by_hand() -> None:
    a = analysis.active_agents({"steps": hand_steps()})
    assert a["episodes_running"] == [2, 2, 2, 1]
    assert a["mean_active"] == [2.0, 2.0, 1.5, 1.0]
    assert a["share_active"]["agent_1"] == [1.0, 1.0, 0.5, 0.0]


def test_alignment_and_paired_tests_by_hand() -> None:
    base = hand_steps()
    other = dict(base, cosine=[[0.3, 0.3, 0.6, None], [0.6, 0.8, 0.3, 0.4]])
    al = analysis.hidden_state_alignment({"steps": other}, {"steps": base})
    assert al["delta"] == pytest.approx([0.15, 0.25, 0.15, 0.2])
    assert al["total"] == pytest.approx(0.75) and al["n"] == [2, 2, 2, 1]
    d = np.array([0.1, 0.4])  # step 1
    assert al["ttest"][1]["t"] == pytest.approx(d.mean() / (d.std(ddof=1) / math.sqrt(2)))
    assert al["ttest"][1]["p"] == pytest.approx(sps.ttest_rel([0.3, 0.8], [0.2, 0.4]).pvalue)
    cmp = analysis.compare_policies({"steps": other}, {"steps": base}, steps=(1,))
    sums = np.array([0.3 + 0.3 + 0.6 - 0.6, 2.1 - 1.4])
    assert cmp["cumulative"]["mean_diff"] == pytest.approx(sums.mean()) and "ttest_rel" in cmp["test"]
    assert math.isnan(analysis.paired_ttest([1, 2, 3], [1, 2, 3])["p"])  # identical: no test


def per_episode(successes: list[int]) -> dict:
    return {
        "per_episode": [
            {"episode_index": i, "instr_id": str(i), "agents": {"agent_0": {"SR": float(s), "SPL": s * 0.5}}}
            for i, s in enumerate(successes)
        ]
    }


def test_discordant_pairs_and_mcnemar_by_hand() -> None:
    d = analysis.discordant_pairs(per_episode([1, 1, 1, 0, 1]), per_episode([0, 0, 0, 0, 1]))
    assert (d["gained"], d["lost"], d["discordant"], d["n"]) == (3, 0, 3, 5)
    assert d["episodes_gained"] == [0, 1, 2] and d["p"] == pytest.approx(0.25)  # 2 * 0.5**3
    d = analysis.discordant_pairs(per_episode([1, 0, 1, 0]), per_episode([0, 1, 1, 0]))
    assert (d["gained"], d["lost"], d["p"]) == (1, 1, 1.0)
    t = analysis.paired_outcome_test(per_episode([1, 1, 0]), per_episode([0, 1, 1]), metric="SPL")
    assert t["mean_diff"] == 0.0 and t["n"] == 3
