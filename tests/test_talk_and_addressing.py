"""Talk rounds (``EnvConfig.talk_rounds``) and addressed messages (``EnvConfig.addressing``).

On procedural world seed 4711 (the tiny world's sizes; no other test uses this seed): in a talk
round nobody moves, a message sent there is observed by the partner before its first move, every
send is charged, ``max_steps`` counts moves only, and PettingZoo's API, seed and render tests
pass. With ``addressing="direct"`` a message reaches only its recipients and costs one unit, and
all-ones ``to`` delivers what broadcast delivers. Both cores agree on both options in
tests/test_torch_core.py.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, render_test
from pettingzoo.utils.conversions import parallel_to_aec

from coopvln_env.core import EnvConfig, RewardConfig, VectorCoopVLN
from coopvln_env.errors import ActionError, ConfigError
from coopvln_env.pettingzoo_env import CoopVLNParallelEnv

WORLD_SEED = 4711
MSG = 8


@pytest.fixture(scope="module")
def world():
    from coopvln_env.worlds import load_world
    from tests.helpers import tiny_procedural_config

    return load_world(procedural_config=dataclasses.replace(tiny_procedural_config(), seed=WORLD_SEED))


def parallel(world, **options) -> CoopVLNParallelEnv:
    return CoopVLNParallelEnv(world, split="train", msg_dim=MSG, **options)


def legal_moves(env, obs, rng) -> dict[str, int]:
    return {a: int(rng.choice(np.flatnonzero(obs[a]["move_mask"]))) for a in env.agents}


def actions(env, moves, sends, payload=None, to=None) -> dict:
    """Per-agent actions; ``payload(a)`` the message, ``to(a)`` the recipients (direct only)."""
    out = {}
    for a in env.agents:
        act = {"move": moves[a], "send": sends.get(a, 0)}
        act["message"] = np.full(MSG, 0.0, np.float32) if payload is None else payload(a)
        if "to" in env.action_space(a).spaces:
            act["to"] = np.ones(len(env.possible_agents), np.int8) if to is None else to(a)
        out[a] = act
    return out


def tag(a: str) -> np.ndarray:
    """A payload that says who sent it."""
    return np.full(MSG, 1.0 + int(a.split("_")[1]), np.float32)


# ----------------------------------------------------------------------------- talk rounds
def test_default_spaces_have_no_new_keys(world) -> None:
    env = parallel(world)
    assert "talk_round" not in env.observation_space("agent_0").spaces
    assert "messages" not in env.observation_space("agent_0").spaces
    assert "to" not in env.action_space("agent_0").spaces
    explicit = parallel(world, talk_rounds=0, addressing="broadcast")
    assert explicit.observation_space("agent_0") == env.observation_space("agent_0")


def test_no_move_in_a_talk_round_and_its_message_arrives_before_the_first_move(world) -> None:
    env = parallel(world, talk_rounds=2, instruction_access="leader", budget=3)
    k = env.core.STOP
    rng = np.random.default_rng(0)
    for episode in range(6):
        obs, infos = env.reset(seed=episode)
        start = {a: infos[a]["viewpoint"] for a in env.agents}
        for r in range(2):
            for a in env.agents:
                assert obs[a]["talk_round"].tolist() == [1] and obs[a]["talk_round"].dtype == np.int8
                assert np.flatnonzero(obs[a]["move_mask"]).tolist() == [k]  # only the no-op
                assert env.oracle.teacher_action(a) == k
            sends = {"agent_0": int(r == 1)}  # the leader speaks in the last talk round
            obs, rewards, term, trunc, infos = env.step(
                actions(env, legal_moves(env, obs, rng), sends, payload=tag)
            )
            assert env.agents == ["agent_0", "agent_1"]
            assert not any(term.values()) and not any(trunc.values())
            for a in env.agents:
                assert infos[a]["viewpoint"] == start[a]
                assert infos[a]["step"] == 0 and obs[a]["step_fraction"].tolist() == [0.0]
                assert rewards[a] == 0.0
                assert not infos[a]["finished"] and not infos[a]["illegal_move"]
        # The observation agent_1 acts on at its first move holds the leader's talk-round message.
        assert obs["agent_1"]["talk_round"].tolist() == [0]
        assert obs["agent_1"]["message_from"].tolist() == [1]
        np.testing.assert_array_equal(obs["agent_1"]["message"], tag("agent_0"))
        assert infos["agent_0"]["transmissions_used"] == 1
        assert obs["agent_0"]["budget_left"].tolist() == [np.float32(2 / 3)]
        assert obs["agent_0"]["move_mask"][:-1].any()  # real candidates again
        assert env.sends("agent_0") == [(-1, 0)]  # talk round 1 of 2: step 1 - 2
        obs, _, _, _, infos = env.step(actions(env, {a: 0 for a in env.agents}, {}))
        assert all(infos[a]["step"] == 1 for a in env.agents)


def test_a_move_in_a_talk_round_stays_or_raises(world) -> None:
    env = parallel(world, talk_rounds=1)
    obs, infos = env.reset(seed=1)
    _, _, term, _, after = env.step(actions(env, {a: 0 for a in env.agents}, {}))
    assert all(after[a]["illegal_move"] for a in env.agents) and not any(term.values())
    assert all(after[a]["viewpoint"] == infos[a]["viewpoint"] for a in env.agents)
    strict = parallel(world, talk_rounds=1, illegal_move="raise")
    strict.reset(seed=1)
    moves = {"agent_0": strict.core.STOP, "agent_1": 0}
    with pytest.raises(
        ActionError, match=r"agent_1: action field 'move' must be \d+ \(the no-op\) in a talk round"
    ):
        strict.step(actions(strict, moves, {}))


def test_max_steps_counts_moves_only(world) -> None:
    """Never stopping, every agent is truncated after max_steps moves, i.e. R + max_steps steps."""
    talk, max_steps = 3, 4
    core = VectorCoopVLN(
        world,
        num_envs=5,
        seed=0,
        config=EnvConfig(talk_rounds=talk, max_steps=max_steps, msg_dim=MSG, autoreset=False),
    )
    obs, _ = core.reset(seed=0)
    e, n = 5, core.num_agents
    for t in range(talk + max_steps):
        move = np.where(obs["talk_round"][..., 0] == 1, core.STOP, 0)  # candidate 0 always exists
        obs, _, term, trunc, infos = core.step(
            {"move": move, "send": np.zeros((e, n), int), "message": np.zeros((e, n, MSG), np.float32)}
        )
        assert not term.any()
        assert trunc.all() == (t == talk + max_steps - 1) and trunc.any() == trunc.all()
        assert (infos["step"] == max(0, t + 1 - talk)).all()
        np.testing.assert_array_equal(obs["step_fraction"][..., 0], np.float32(infos["step"] / max_steps))
    assert not infos["active"].any()


def test_every_send_is_charged_and_the_budget_binds_in_talk_rounds(world) -> None:
    core = VectorCoopVLN(
        world,
        num_envs=3,
        seed=0,
        config=EnvConfig(talk_rounds=2, budget=1, msg_dim=MSG, rewards=RewardConfig(message_cost=0.25)),
    )
    core.reset(seed=2)
    e, n = 3, core.num_agents
    always = {"move": np.full((e, n), core.STOP), "send": np.ones((e, n), int)}
    always["message"] = np.ones((e, n, MSG), np.float32)
    obs, rewards, _, _, infos = core.step(always)  # talk round 0: everybody sends, and pays
    assert infos["transmitted"].all() and (infos["transmissions_used"] == 1).all()
    np.testing.assert_array_equal(rewards, np.float32(-0.25))
    assert (obs["send_mask"] == [1, 0]).all() and (obs["budget_left"] == 0).all()
    obs, rewards, _, _, infos = core.step(always)  # talk round 1: nothing left to send
    assert infos["send_blocked"].all() and not infos["transmitted"].any()
    np.testing.assert_array_equal(rewards, np.float32(0.0))


def test_a_budget_above_max_steps_plus_talk_rounds_transmits_as_unlimited(world) -> None:
    def transmissions(budget):
        config = EnvConfig(talk_rounds=2, max_steps=5, budget=budget, msg_dim=MSG, autoreset=False)
        core = VectorCoopVLN(world, num_envs=4, seed=0, config=config)
        obs, _ = core.reset(seed=3)
        rng = np.random.default_rng(0)
        sent = []
        while core.active.any():
            mask = obs["move_mask"].astype(bool)
            move = (rng.random(mask.shape) * mask).argmax(-1)
            act = {
                "move": move,
                "send": np.ones(move.shape, int),
                "message": np.ones((4, 2, MSG), np.float32),
            }
            obs, _, _, _, infos = core.step(act)
            sent.append(infos["transmitted"].copy())
        return np.array(sent)

    unlimited = transmissions(None)
    assert unlimited.sum(0).max() == 7  # an agent that never stops sends R + max_steps times
    np.testing.assert_array_equal(transmissions(7), unlimited)
    np.testing.assert_array_equal(transmissions(2**31 - 1), unlimited)
    assert transmissions(6).sum(0).max() == 6


def test_transmissions_never_exceed_the_budget_with_talk_rounds(world) -> None:
    @settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(
        talk=st.integers(0, 4),
        budget=st.integers(0, 6),
        max_steps=st.integers(1, 6),
        num_agents=st.integers(1, 4),
        finished_can_send=st.booleans(),
        direct=st.booleans(),
        send_rate=st.floats(0.0, 1.0),
        seed=st.integers(0, 2**16),
    )
    def check(talk, budget, max_steps, num_agents, finished_can_send, direct, send_rate, seed):
        config = EnvConfig(
            talk_rounds=talk,
            budget=budget,
            max_steps=max_steps,
            num_agents=num_agents,
            finished_can_send=finished_can_send,
            addressing="direct" if direct else "broadcast",
            msg_dim=4,
            autoreset=False,
        )
        e, n = 3, num_agents
        core = VectorCoopVLN(world, num_envs=e, seed=seed, config=config)
        obs, _ = core.reset(seed=seed)
        rng = np.random.default_rng(seed)
        total = np.zeros((e, n), int)
        steps = 0
        while core.active.any():
            mask = obs["move_mask"].astype(bool)
            act = {
                "move": (rng.random(mask.shape) * mask).argmax(-1),
                "send": (rng.random((e, n)) < send_rate).astype(int),
                "message": rng.standard_normal((e, n, 4)).astype(np.float32),
            }
            if direct:
                act["to"] = (rng.random((e, n, n)) < 0.5).astype(np.int8)
            obs, _, _, _, infos = core.step(act)
            total += infos["transmitted"]
            assert (obs["send_mask"][..., 1] == 0)[infos["transmissions_used"] >= budget].all()
            steps += 1
        assert steps <= talk + max_steps
        assert (total <= budget).all()
        np.testing.assert_array_equal(total, infos["transmissions_used"])

    check()


# ----------------------------------------------------------------------------- addressed messages
def test_a_message_to_one_partner_reaches_only_that_partner_and_costs_one(world) -> None:
    env = parallel(world, num_agents=3, addressing="direct", budget=3)
    assert env.action_space("agent_0").spaces["to"].n == 3
    assert env.observation_space("agent_0").spaces["messages"].shape == (2, MSG)
    env.reset(seed=0)
    to = {"agent_0": [0, 0, 1], "agent_1": [1, 1, 1], "agent_2": [0, 1, 1]}  # agent_2 to agent_1
    sends = {"agent_0": 1, "agent_2": 1}
    obs, _, _, _, infos = env.step(
        actions(env, {a: 0 for a in env.agents}, sends, payload=tag, to=lambda a: np.array(to[a], np.int8))
    )
    # agent_2 hears agent_0 only; agent_1 hears agent_2 only; agent_0 hears nobody.
    assert obs["agent_0"]["message_from"].tolist() == [0, 0]
    assert obs["agent_1"]["message_from"].tolist() == [0, 1]
    assert obs["agent_2"]["message_from"].tolist() == [1, 0]
    np.testing.assert_array_equal(obs["agent_2"]["messages"], [tag("agent_0"), np.zeros(MSG)])
    np.testing.assert_array_equal(obs["agent_1"]["messages"], [np.zeros(MSG), tag("agent_2")])
    np.testing.assert_array_equal(obs["agent_2"]["message"], tag("agent_0"))
    np.testing.assert_array_equal(obs["agent_0"]["message"], np.zeros(MSG))
    assert [infos[a]["transmissions_used"] for a in env.agents] == [1, 0, 1]
    # Two recipients cost one unit too; the own bit and an empty mask reach nobody, and still cost.
    to = {"agent_0": [1, 1, 1], "agent_1": [0, 1, 0], "agent_2": [0, 0, 0]}
    obs, _, _, _, infos = env.step(
        actions(
            env,
            {a: 0 for a in env.agents},
            {a: 1 for a in env.agents},
            payload=tag,
            to=lambda a: np.array(to[a], np.int8),
        )
    )
    assert [infos[a]["transmissions_used"] for a in env.possible_agents] == [2, 1, 2]
    assert obs["agent_1"]["message_from"].tolist() == [1, 0]
    assert obs["agent_2"]["message_from"].tolist() == [1, 0]
    assert obs["agent_0"]["message_from"].tolist() == [0, 0]


@pytest.mark.parametrize("num_agents", [2, 3, 4])
def test_all_ones_delivers_what_broadcast_delivers(world, num_agents) -> None:
    e = 4
    cores = {
        mode: VectorCoopVLN(
            world,
            num_envs=e,
            seed=0,
            config=EnvConfig(num_agents=num_agents, addressing=mode, msg_dim=MSG, budget=None),
        )
        for mode in ("broadcast", "direct")
    }
    obs = {mode: core.reset(seed=5)[0] for mode, core in cores.items()}
    rng = np.random.default_rng(1)
    n = num_agents
    for _ in range(12):
        mask = obs["broadcast"]["move_mask"].astype(bool)
        act = {
            "move": (rng.random(mask.shape) * mask).argmax(-1),
            "send": (rng.random((e, n)) < 0.6).astype(int),
            "message": rng.standard_normal((e, n, MSG)).astype(np.float32),
        }
        out = {"broadcast": cores["broadcast"].step(act)}
        out["direct"] = cores["direct"].step({**act, "to": np.ones((e, n, n), np.int8)})
        obs = {mode: o[0] for mode, o in out.items()}
        rows = obs["direct"].pop("messages")
        for key, value in obs["broadcast"].items():
            np.testing.assert_array_equal(obs["direct"][key], value, err_msg=key)
        for b, d in zip(out["broadcast"][1:4], out["direct"][1:4]):
            np.testing.assert_array_equal(b, d)
        # Each row is the partner's payload where it was heard, zeros elsewhere.
        partners = cores["direct"].lut.partner_index
        heard = obs["direct"]["message_from"].astype(bool)
        want = np.where(heard[..., None], act["message"][:, partners], 0.0)
        np.testing.assert_array_equal(rows, want)
        obs["direct"]["messages"] = rows


@pytest.mark.parametrize(
    "value, match",
    [
        (np.ones(2, np.int8), r"agent_1: action field 'to' must have shape \(3,\), got \(2,\)"),
        (np.array([0, 2, 1]), r"agent_1: action field 'to' is outside \[0, 1\]"),
        (np.array([0, -1, 1]), r"agent_1: action field 'to' is outside \[0, 1\]"),
        (np.array([0.0, 0.5, 1.0]), r"agent_1: action field 'to' must be an integer"),
        (np.array(["a", "b", "c"]), r"agent_1: action field 'to' must hold integers"),
    ],
)
def test_a_bad_recipient_mask_names_the_agent_and_the_field(world, value, match) -> None:
    env = parallel(world, num_agents=3, addressing="direct")
    env.reset(seed=0)
    acts = actions(env, {a: 0 for a in env.agents}, {})
    acts["agent_1"]["to"] = value
    with pytest.raises(ActionError, match=match):
        env.step(acts)
    ok = actions(env, {a: 0 for a in env.agents}, {})
    ok["agent_1"]["to"] = np.array([True, False, True])  # bools and whole floats are 0/1 too
    ok["agent_2"]["to"] = np.array([1.0, 0.0, 1.0])
    env.step(ok)
    missing = actions(env, {a: 0 for a in env.agents}, {})
    del missing["agent_0"]["to"]
    with pytest.raises(ActionError, match="agent_0: action needs fields"):
        env.step(missing)


def test_unknown_option_values_are_config_errors(world) -> None:
    with pytest.raises(ConfigError, match="addressing"):
        EnvConfig(addressing="unicast")
    for bad in (-1, 1.5, True, "1"):
        with pytest.raises(ConfigError, match="talk_rounds"):
            EnvConfig(talk_rounds=bad)


# ----------------------------------------------------------------------------- PettingZoo's tests
PZ_OPTIONS = [
    dict(talk_rounds=1, instruction_access="leader", budget=3),
    dict(talk_rounds=2, absorbing=True, budget=None),
    dict(talk_rounds=1, num_agents=3, addressing="direct", budget=3),
    dict(num_agents=3, addressing="direct", message_source="observation"),
]


@pytest.mark.parametrize("options", PZ_OPTIONS, ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()))
def test_pettingzoo_api_seed_and_render_tests_pass(world, options) -> None:
    def make(render_mode=None):
        return CoopVLNParallelEnv(world, split="train", msg_dim=MSG, render_mode=render_mode, **options)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        parallel_api_test(make(), num_cycles=200)
        api_test(parallel_to_aec(make()), num_cycles=50)
        parallel_seed_test(make, num_cycles=200)
    pytest.importorskip("matplotlib")
    render_test(
        lambda render_mode=None: parallel_to_aec(make(render_mode)),
        custom_tests={"ansi": lambda res: "agent_0" in res},
    )


def test_state_stays_in_its_space_with_talk_rounds_and_no_budget(world) -> None:
    env = parallel(world, talk_rounds=3, budget=None, finished_can_send=True, absorbing=True, max_steps=4)
    obs, _ = env.reset(seed=0)
    msg = np.ones(MSG, np.float32)
    while env.agents:
        moves = {a: 0 if obs[a]["move_mask"][0] else env.core.STOP for a in env.agents}
        obs, *_ = env.step({a: {"move": moves[a], "send": 1, "message": msg} for a in env.agents})
        assert env.state_space.contains(env.state())
    assert env.core.used.max() == 3 + 4  # every talk round and every move sent
