"""The learnable discrete channel, ``EnvConfig.message_source="token"`` (MPE speaker-listener style).

On procedural world seed 5151 (the tiny world's sizes; no other test uses this seed): the action's
``message`` is ``MultiDiscrete([V] * T)``; the ids a sender transmits arrive unchanged in each
receiver's ``message_ids`` row for that sender one step later, within budget, and never when
unsent, blocked or (``addressing="direct"``) addressed elsewhere; both cores agree; PettingZoo's
API and seed tests pass; bad ids are errors naming the agent and the id; the flat-discrete,
batched and RLlib adapters expose the tokens in their action and mask, and their one-hot in the
observation (RLlib's PPO trains through them in tests/test_rllib_vectorized.py).
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
from gymnasium import spaces
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test
from pettingzoo.utils.conversions import parallel_to_aec

from coopvln_env.core import EnvConfig, VectorCoopVLN
from coopvln_env.errors import ActionError, ConfigError
from coopvln_env.pettingzoo_env import CoopVLNParallelEnv

WORLD_SEED = 5151
V, T = 5, 2


@pytest.fixture(scope="module")
def world():
    from coopvln_env.worlds import load_world
    from tests.helpers import tiny_procedural_config

    return load_world(procedural_config=dataclasses.replace(tiny_procedural_config(), seed=WORLD_SEED))


def token_config(**options) -> EnvConfig:
    return EnvConfig(**{"message_source": "token", "vocab_size": V, "message_tokens": T, **options})


def parallel(world, **options) -> CoopVLNParallelEnv:
    return CoopVLNParallelEnv(
        world,
        **{"split": "train", "message_source": "token", "vocab_size": V, "message_tokens": T, **options},
    )


def stay(env, obs) -> dict[str, int]:
    """A legal move for each live agent that keeps it walking (its first candidate, else STOP)."""
    out = {}
    for a in env.agents:
        legal = np.flatnonzero(obs[a]["move_mask"])
        out[a] = int(legal[0])
    return out


def act(env, moves, sends=None, tokens=None, to=None) -> dict:
    sends, tokens, to = sends or {}, tokens or {}, to or {}
    out = {}
    for a in env.agents:
        out[a] = {
            "move": moves[a],
            "send": sends.get(a, 0),
            "message": np.asarray(tokens.get(a, np.zeros(T, np.int64))),
        }
        if "to" in env.action_space(a).spaces:
            out[a]["to"] = np.asarray(to.get(a, np.ones(len(env.possible_agents), np.int8)))
    return out


# ----------------------------------------------------------------------------- configuration
def test_token_spaces(world) -> None:
    env = parallel(world)
    action = env.action_space("agent_0")
    assert isinstance(action["message"], spaces.MultiDiscrete)
    assert action["message"].nvec.tolist() == [V] * T
    obs_space = env.observation_space("agent_0")
    ids = obs_space["message_ids"]
    assert (
        ids.shape == (1, T) and ids.dtype == np.int64 and int(ids.low.min()) == 0 and int(ids.high.max()) == V
    )
    assert "message" not in obs_space.spaces and "messages" not in obs_space.spaces
    assert obs_space["message_from"].shape == (1,)
    three = parallel(world, num_agents=3, addressing="direct")
    assert three.observation_space("agent_1")["message_ids"].shape == (2, T)
    assert "messages" not in three.observation_space("agent_1").spaces  # message_ids is per partner


def test_default_spaces_and_outputs_ignore_the_token_fields(world) -> None:
    """The token fields change nothing under the other sources: same spaces, same rollout."""
    for source in ("action", "observation"):
        plain = VectorCoopVLN(world, 3, EnvConfig(message_source=source, msg_dim=8), seed=0)
        other = VectorCoopVLN(
            world, 3, EnvConfig(message_source=source, msg_dim=8, vocab_size=3, message_tokens=4), seed=0
        )
        assert "message_ids" not in plain.single_observation_space.spaces
        assert plain.single_observation_space == other.single_observation_space
        assert plain.single_action_space == other.single_action_space
        obs_a, obs_b = plain.reset(seed=1)[0], other.reset(seed=1)[0]
        rng = np.random.default_rng(0)
        for _ in range(12):
            for key in obs_a:
                np.testing.assert_array_equal(obs_a[key], obs_b[key], err_msg=key)
            mask = obs_a["move_mask"].astype(bool)
            action = {"move": (rng.random(mask.shape) * mask).argmax(-1), "send": rng.integers(0, 2, (3, 2))}
            if source == "action":
                action["message"] = rng.standard_normal((3, 2, 8)).astype(np.float32)
            out_a, out_b = plain.step(action), other.step(action)
            obs_a, obs_b = out_a[0], out_b[0]
            for a, b in zip(out_a[1:4], out_b[1:4]):
                np.testing.assert_array_equal(a, b)
        assert plain.np_random.integers(1 << 30) == other.np_random.integers(1 << 30)


@pytest.mark.parametrize(
    "options, match",
    [
        (dict(vocab_size=1), r"EnvConfig\.vocab_size must be >= 2, got 1"),
        (dict(vocab_size=0), r"EnvConfig\.vocab_size must be >= 2, got 0"),
        (dict(vocab_size=2.0), r"EnvConfig\.vocab_size must be an integer, got 2\.0"),
        (dict(vocab_size=True), r"EnvConfig\.vocab_size must be an integer, got True"),
        (dict(vocab_size="8"), r"EnvConfig\.vocab_size must be an integer, got '8'"),
        (dict(message_tokens=0), r"EnvConfig\.message_tokens must be >= 1, got 0"),
        (dict(message_tokens=None), r"EnvConfig\.message_tokens must be an integer, got None"),
        (dict(message_source="tokens"), r"EnvConfig\.message_source='tokens': must be one of"),
    ],
)
def test_bad_token_options_are_config_errors_naming_the_field(options, match) -> None:
    with pytest.raises(ConfigError, match=match):
        EnvConfig(**{"message_source": "token", **options})


# ----------------------------------------------------------------------------- delivery
def test_ids_arrive_unchanged_one_step_later_and_only_then(world) -> None:
    env = parallel(world, budget=2)
    obs, _ = env.reset(seed=0)
    assert obs["agent_1"]["message_ids"].tolist() == [[V] * T]  # nothing has arrived yet
    assert obs["agent_1"]["message_from"].tolist() == [0]
    obs, _, _, _, infos = env.step(act(env, stay(env, obs), {"agent_0": 1}, {"agent_0": [3, 1]}))
    assert infos["agent_0"]["transmitted"] and not infos["agent_1"]["transmitted"]
    assert obs["agent_1"]["message_ids"].tolist() == [[3, 1]] and obs["agent_1"]["message_from"].tolist() == [
        1
    ]
    assert obs["agent_0"]["message_ids"].tolist() == [[V] * T]  # agent_1 did not send
    assert obs["agent_1"]["message_ids"].dtype == np.int64
    # An unsent token (send 0) is not delivered; the inbox holds only this step's arrivals.
    obs, *_ = env.step(act(env, stay(env, obs), {}, {"agent_0": [4, 4], "agent_1": [2, 2]}))
    assert obs["agent_1"]["message_ids"].tolist() == [[V] * T] and obs["agent_1"][
        "message_from"
    ].tolist() == [0]
    obs, *_ = env.step(
        act(env, stay(env, obs), {"agent_0": 1, "agent_1": 1}, {"agent_0": [0, 4], "agent_1": [2, 0]})
    )
    assert obs["agent_1"]["message_ids"].tolist() == [[0, 4]] and obs["agent_0"]["message_ids"].tolist() == [
        [2, 0]
    ]
    # agent_0's budget (2) is spent: its send is blocked and nothing arrives.
    assert obs["agent_0"]["send_mask"].tolist() == [1, 0]
    obs, _, _, _, infos = env.step(act(env, stay(env, obs), {"agent_0": 1}, {"agent_0": [1, 1]}))
    assert infos["agent_0"]["send_blocked"] and not infos["agent_0"]["transmitted"]
    assert obs["agent_1"]["message_ids"].tolist() == [[V] * T]


def test_ids_arrive_exactly_when_transmitted_within_budget(world) -> None:
    @settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(
        budget=st.one_of(st.none(), st.integers(0, 4)),
        num_agents=st.integers(1, 4),
        talk_rounds=st.integers(0, 2),
        direct=st.booleans(),
        finished_can_send=st.booleans(),
        autoreset=st.booleans(),
        vocab=st.integers(2, 6),
        tokens=st.integers(1, 3),
        send_rate=st.floats(0.0, 1.0),
        seed=st.integers(0, 2**16),
    )
    def check(
        budget, num_agents, talk_rounds, direct, finished_can_send, autoreset, vocab, tokens, send_rate, seed
    ):
        config = EnvConfig(
            message_source="token",
            vocab_size=vocab,
            message_tokens=tokens,
            budget=budget,
            num_agents=num_agents,
            talk_rounds=talk_rounds,
            addressing="direct" if direct else "broadcast",
            finished_can_send=finished_can_send,
            autoreset=autoreset,
            max_steps=5,
        )
        e, n = 3, num_agents
        core = VectorCoopVLN(world, num_envs=e, seed=seed, config=config)
        obs, _ = core.reset(seed=seed)
        rng = np.random.default_rng(seed)
        partners = [[j for j in range(n) if j != r] for r in range(n)]
        used = np.zeros((e, n), int)
        for _ in range(talk_rounds + 8):
            mask = obs["move_mask"].astype(bool)
            action = {
                "move": (rng.random(mask.shape) * mask).argmax(-1),
                "send": (rng.random((e, n)) < send_rate).astype(np.int64),
                "message": rng.integers(0, vocab, (e, n, tokens)),
            }
            to = np.ones((e, n, n), bool)
            if direct:
                to = rng.random((e, n, n)) < 0.5
                action["to"] = to.astype(np.int8)
            could_send = obs["send_mask"][..., 1] == 1
            resetting = np.zeros(e, bool) if not autoreset else ~core.active.reshape(e, n).any(1)
            obs, _, _, _, infos = core.step(action)
            sent = infos["transmitted"]
            # A send goes out exactly when the policy's send mask allowed it (budget, liveness).
            want_sent = (action["send"] == 1) & could_send & ~resetting[:, None]
            np.testing.assert_array_equal(sent, want_sent)
            used = np.where(resetting[:, None], 0, used) + sent
            if budget is not None:
                assert (used <= budget).all()
            np.testing.assert_array_equal(infos["transmissions_used"][~resetting], used[~resetting])
            ids, heard = obs["message_ids"], obs["message_from"]
            assert ids.shape == (e, n, n - 1, tokens) and ids.dtype == np.int64
            for env_i in range(e):
                for r in range(n):
                    for slot, p in enumerate(partners[r]):
                        arrived = bool(sent[env_i, p] and to[env_i, p, r]) and not resetting[env_i]
                        assert heard[env_i, r, slot] == arrived
                        want = action["message"][env_i, p] if arrived else np.full(tokens, vocab)
                        np.testing.assert_array_equal(ids[env_i, r, slot], want)
            if not autoreset and not infos["active"].any():
                obs, _ = core.reset()
                used[:] = 0

    check()


def test_direct_addressing_with_tokens_for_three_agents(world) -> None:
    env = parallel(world, num_agents=3, addressing="direct", budget=3)
    assert env.action_space("agent_0")["to"].n == 3
    obs, _ = env.reset(seed=0)
    # agent_0 -> agent_2 only; agent_2 -> agent_1 only; agent_1 sends to everybody.
    to = {"agent_0": [0, 0, 1], "agent_1": [1, 1, 1], "agent_2": [0, 1, 0]}
    tokens = {"agent_0": [1, 2], "agent_1": [3, 4], "agent_2": [0, 0]}
    sends = {a: 1 for a in env.agents}
    obs, _, _, _, infos = env.step(act(env, stay(env, obs), sends, tokens, to))
    none = [V] * T
    assert obs["agent_0"]["message_from"].tolist() == [1, 0]  # partners [agent_1, agent_2]
    assert obs["agent_0"]["message_ids"].tolist() == [[3, 4], none]
    assert obs["agent_1"]["message_from"].tolist() == [0, 1]  # partners [agent_0, agent_2]
    assert obs["agent_1"]["message_ids"].tolist() == [none, [0, 0]]
    assert obs["agent_2"]["message_from"].tolist() == [1, 1]  # partners [agent_0, agent_1]
    assert obs["agent_2"]["message_ids"].tolist() == [[1, 2], [3, 4]]
    assert [infos[a]["transmissions_used"] for a in env.agents] == [1, 1, 1]  # one unit each
    # An empty recipient mask still costs one unit and reaches nobody.
    obs, _, _, _, infos = env.step(act(env, stay(env, obs), {"agent_1": 1}, tokens, {"agent_1": [0, 0, 0]}))
    assert infos["agent_1"]["transmitted"] and infos["agent_1"]["transmissions_used"] == 2
    assert all(obs[a]["message_ids"].tolist() == [none, none] for a in env.agents)


def test_reset_at_clears_the_restarted_envs_ids(world) -> None:
    core = VectorCoopVLN(world, 3, token_config(autoreset=False, budget=None), seed=0)
    core.reset(seed=0)
    ones = np.ones((3, 2), np.int64)
    obs = core.step(
        {"move": np.zeros((3, 2), np.int64), "send": ones, "message": np.ones((3, 2, T), np.int64)}
    )[0]
    assert (obs["message_ids"] == 1).all()
    obs = core.reset_at(np.array([1]))
    assert (obs["message_ids"][1] == V).all() and (obs["message_from"][1] == 0).all()
    assert (obs["message_ids"][[0, 2]] == 1).all()


# ----------------------------------------------------------------------------- both cores
TORCH_VARIANTS = [
    dict(),
    dict(budget=None, finished_can_send=True, num_agents=3),
    dict(addressing="direct", num_agents=3, budget=2, talk_rounds=1),
    dict(addressing="direct", num_agents=2, budget=None, autoreset=False),
    dict(num_agents=1),
    dict(num_agents=4, vocab_size=2, message_tokens=3, instruction_access="leader"),
]


@pytest.mark.parametrize(
    "options", TORCH_VARIANTS, ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()) or "token"
)
def test_numpy_and_torch_cores_agree(world, options) -> None:
    torch = pytest.importorskip("torch")
    from coopvln_env.core.torch_core import TorchVectorCoopVLN
    from tests.test_torch_core import assert_same

    config = token_config(**options)
    e, n = 4, config.num_agents
    ref = VectorCoopVLN(world, e, config, seed=0)
    dev = TorchVectorCoopVLN(world, e, config, seed=0)
    (obs, info), (obs_t, info_t) = ref.reset(seed=1), dev.reset(seed=1)
    assert_same(obs, obs_t, "reset obs")
    assert_same(info, info_t, "reset infos")
    rng = np.random.default_rng(0)
    for t in range(25):
        mask = obs["move_mask"].astype(bool)
        action = {
            "move": (rng.random(mask.shape) * mask).argmax(-1),
            "send": (rng.random((e, n)) < 0.6).astype(np.int64),
            "message": rng.integers(0, config.vocab_size, (e, n, config.message_tokens)),
        }
        if config.addressing == "direct":
            action["to"] = (rng.random((e, n, n)) < 0.5).astype(np.int8)
        out_n = ref.step(action)
        tensors = {k: torch.as_tensor(v) for k, v in action.items()}
        if t % 4 == 1:  # token ids as whole floats: the same ids
            tensors["message"] = tensors["message"].double()
        out_t = dev.step(action if t % 3 == 2 else tensors)
        for name, a, b in zip(("obs", "rewards", "terminated", "truncated", "infos"), out_n, out_t):
            assert_same(a, b, f"{name} at step {t}")
        obs = out_n[0]
        if not config.autoreset and not out_n[4]["active"].any():
            obs = ref.reset()[0]
            assert_same(obs, dev.reset()[0], f"reset after step {t}")


def test_bad_ids_give_the_same_error_in_both_cores(world) -> None:
    torch = pytest.importorskip("torch")
    from coopvln_env.core.torch_core import TorchVectorCoopVLN

    config = token_config()
    ref, dev = VectorCoopVLN(world, 2, config, seed=0), TorchVectorCoopVLN(world, 2, config, seed=0)
    ref.reset(seed=0)
    dev.reset(seed=0)
    ok = {"move": np.zeros((2, 2), np.int64), "send": np.zeros((2, 2), np.int64)}
    ids = np.zeros((2, 2, T), np.int64)
    outside, negative, nan = ids.copy(), ids.copy(), ids.astype(np.float64)
    outside[1, 0, 1], negative[0, 1, 0], nan[1, 1, 1] = V, -1, np.nan
    cases = [
        (outside, r"agent_0 \(env 1\): action field 'message' holds token id 5, not an integer in \[0, 5\)"),
        (negative, r"agent_1 \(env 0\): action field 'message' holds token id -1"),
        (nan, r"agent_1 \(env 1\): action field 'message' holds token id nan"),
        (ids.astype(bool), r"action field 'message' must hold integer token ids, got dtype bool"),
        (ids[..., :1], r"action field 'message' must have shape \(2, 2, 2\), got \(2, 2, 1\)"),
    ]
    for value, match in cases:
        for core, wrap in ((ref, np.asarray), (dev, torch.as_tensor), (dev, np.asarray)):
            with pytest.raises(ActionError, match=match):
                core.step({**ok, "message": wrap(value)})


# ----------------------------------------------------------------------------- PettingZoo
@pytest.mark.parametrize(
    "options",
    [
        dict(),
        dict(talk_rounds=1, instruction_access="leader"),
        dict(num_agents=3, addressing="direct", absorbing=True),
    ],
    ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()) or "token",
)
def test_pettingzoo_api_and_seed_tests_pass(world, options) -> None:
    def make():
        return parallel(world, **options)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        parallel_api_test(make(), num_cycles=200)
        api_test(parallel_to_aec(make()), num_cycles=50)
        parallel_seed_test(make, num_cycles=200)


@pytest.mark.parametrize(
    "value, match",
    [
        (np.array([1, V]), r"agent_1: action field 'message' holds token id 5, not an integer in \[0, 5\)"),
        (np.array([-2, 0]), r"agent_1: action field 'message' holds token id -2"),
        (np.array([1.0, 2.5]), r"agent_1: action field 'message' holds token id 2\.5"),
        (np.array([np.nan, 0.0]), r"agent_1: action field 'message' holds token id nan"),
        (np.array([1, 2, 3]), r"agent_1: action field 'message' must have shape \(2,\), got \(3,\)"),
        (np.array([True, False]), r"agent_1: action field 'message' must hold numbers, got dtype bool"),
        (np.array(["a", "b"]), r"agent_1: action field 'message' must hold numbers"),
    ],
)
def test_bad_ids_are_action_errors_naming_agent_and_id(world, value, match) -> None:
    env = parallel(world)
    obs, _ = env.reset(seed=0)
    actions = act(env, stay(env, obs))
    actions["agent_1"]["message"] = value
    with pytest.raises(ActionError, match=match):
        env.step(actions)
    actions["agent_1"]["message"] = np.array([1.0, 4.0])  # whole floats are ids, as for move and send
    env.step(actions)


def test_model_free_policies_send_silent_tokens(world) -> None:
    from coopvln_env.closed_loop import RandomWalkPolicy, StopPolicy

    core = VectorCoopVLN(world, 2, token_config(), seed=0)
    obs, _ = core.reset(seed=0)
    for policy in (StopPolicy(), RandomWalkPolicy(0)):
        action = policy.act(obs)
        assert action["message"].shape == (2, 2, T) and action["message"].dtype == np.int64
        core.step(action)


# ----------------------------------------------------------------------------- adapters
def test_flat_wrapper_joint_action_mask_and_one_hot(world) -> None:
    from coopvln_env.integrations import flat_discrete_env
    from coopvln_env.integrations.flat import split_joint_action

    env = flat_discrete_env(world_obj=world, message_source="token", vocab_size=V, message_tokens=T, budget=1)
    k1 = env.env.core.max_candidates + 1
    codes = V**T
    assert env.action_space("agent_0").n == 2 * k1 * codes
    obs, _ = env.reset(seed=0)
    o = obs["agent_0"]
    assert o["action_mask"].shape == (2 * k1 * codes,) and o["action_mask"].dtype == np.int8
    # Each move x send entry is repeated for every token code.
    blocks = o["action_mask"].reshape(2 * k1, codes)
    assert (blocks == blocks[:, :1]).all()
    # agent_0 sends ids [3, 1] (code 3*V + 1) with its first legal move; agent_1 hears them one-hot.
    move = int(np.flatnonzero(blocks[:, 0].reshape(k1, 2)[:, 1])[0])
    a0 = (2 * move + 1) * codes + 3 * V + 1
    assert split_joint_action(a0, codes) == (move, 1, 3 * V + 1)
    a1 = int(np.flatnonzero(obs["agent_1"]["action_mask"])[0])
    obs, _, _, _, infos = env.step({"agent_0": a0, "agent_1": a1})
    assert infos["agent_0"]["transmitted"]
    layout = {f.key: f for f in env._layout}
    start = sum(f.size for f in env._layout[: [f.key for f in env._layout].index("message_ids")])
    hot = obs["agent_1"]["observation"][start : start + layout["message_ids"].size].reshape(T, V)
    assert hot.tolist() == np.eye(V)[[3, 1]].tolist()
    silent = obs["agent_0"]["observation"][start : start + layout["message_ids"].size]
    assert not silent.any()  # nothing arrived: all zeros
    # Budget spent: no joint action with send = 1 is legal for agent_0 any more, and of the
    # send = 0 ones only token code 0 (the tokens of a message that cannot go out are moot).
    spent = obs["agent_0"]["action_mask"].reshape(k1, 2, codes)
    assert not spent[:, 1].any() and not spent[:, 0, 1:].any() and spent[:, 0, 0].any()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        parallel_api_test(
            flat_discrete_env(world_obj=world, message_source="token", vocab_size=V, message_tokens=T),
            num_cycles=50,
        )
    with pytest.raises(ConfigError, match=r"vocab_size=8, message_tokens=5: the joint"):
        flat_discrete_env(world_obj=world, message_source="token", vocab_size=8, message_tokens=5)


def test_gymnasium_vector_env_multidiscrete_tokens(world) -> None:
    from coopvln_env.integrations.gym_vector import CoopVLNVectorEnv

    env = CoopVLNVectorEnv(
        3, world_obj=world, seed=0, budget=1, message_source="token", vocab_size=V, message_tokens=T
    )
    k1 = env.core.max_candidates + 1
    assert env.single_action_space == spaces.MultiDiscrete([2 * k1] + [V] * T)
    obs, _ = env.reset(seed=0)
    assert obs["action_mask"].shape == (6, 2 * k1 + T * V)
    assert (obs["action_mask"][:, 2 * k1 :] == 1).all()  # every id is legal
    assert env.observation_space.contains(obs)
    mask = obs["action_mask"][:, : 2 * k1].astype(bool).reshape(6, k1, 2)
    moves = mask[..., 1].argmax(1)  # a legal move with a legal send
    actions = np.stack([2 * moves + 1, np.arange(6) % V, (np.arange(6) + 2) % V], axis=1)
    obs, _, _, _, infos = env.step(actions)
    assert infos["transmitted"].all()
    ids = env.core.inbox_ids  # receiver slot e*2 + r hears slot e*2 + (1 - r)
    for slot in range(6):
        sender = slot ^ 1
        assert ids.reshape(6, T)[slot].tolist() == actions[sender, 1:].tolist()
    # The budget (1) is spent: no send, and for each token only id 0 (its value is moot).
    assert (obs["action_mask"][:, : 2 * k1].reshape(6, k1, 2)[..., 1] == 0).all()
    spent = obs["action_mask"][:, 2 * k1 :].reshape(6, T, V)
    assert (spent == np.eye(V, dtype=np.int8)[0]).all()
    with pytest.raises(ActionError, match=r"action entry 1 is 5, outside \[0, 5\)"):
        env.step(np.concatenate([actions[:, :1], np.full((6, T), V)], axis=1))
    with pytest.raises(ActionError, match=r"6 x 3 integers"):
        env.step(actions[:, 0])


def test_sb3_maskable_ppo_trains_with_tokens(world) -> None:
    pytest.importorskip("sb3_contrib")
    from sb3_contrib import MaskablePPO

    from coopvln_env.integrations.sb3 import make_batched_vec_env

    venv = make_batched_vec_env(
        4,
        seed=0,
        world_obj=world,
        budget=1,
        max_steps=5,
        message_source="token",
        vocab_size=V,
        message_tokens=T,
    )
    assert venv.action_masks().shape == (8, venv.venv.mask_size)
    model = MaskablePPO("MlpPolicy", venv, n_steps=16, batch_size=64, n_epochs=1, seed=0, verbose=0)
    model.learn(total_timesteps=256)
    assert venv.illegal_moves == 0 and model.num_timesteps >= 256


@pytest.mark.parametrize("device", [None, "cpu"])
def test_torchrl_batched_env_joint_token_action(world, device) -> None:
    pytest.importorskip("torchrl")
    import torch
    from torchrl.envs.utils import check_env_specs

    from coopvln_env.integrations.torchrl import make_batched_env

    env = make_batched_env(
        3,
        seed=0,
        device=device,
        world_obj=world,
        budget=1,
        message_source="token",
        vocab_size=V,
        message_tokens=T,
    )
    k1 = env.core.max_candidates + 1
    codes = V**T
    assert env.layout.num_actions == 2 * k1 * codes
    assert env.full_action_spec["agents", "action"].space.n == 2 * k1 * codes
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env_specs(env)
    td = env.reset()
    mask = td["agents", "action_mask"]
    assert mask.shape == (3, 2, 2 * k1 * codes)
    blocks = mask.reshape(3, 2, k1, 2, codes)
    move = blocks[..., 1, 0].int().argmax(-1)  # a legal move with a legal send
    code = torch.tensor([[3 * V + 1, 2 * V + 4]]).expand(3, 2)
    td.set(("agents", "action"), (2 * move + 1) * codes + code)
    out = env.step(td)["next"]
    assert out["agents", "info", "transmitted"].all()
    ids = torch.as_tensor(env.core.xp.to_host(env.core.inbox_ids)).reshape(3, 2, T)
    assert ids[:, 1].tolist() == [[3, 1]] * 3 and ids[:, 0].tolist() == [[2, 4]] * 3
    flat = out["agents", "observation"]
    start = next(a for key, a, _, _, _ in env.layout.fields if key == "message_ids")
    hot = flat[:, 1, start : start + T * V].reshape(3, T, V)
    assert hot.argmax(-1).tolist() == [[3, 1]] * 3 and hot.sum().item() == 3 * T
    # The budget (1) is spent: of each legal move, only "no send, code 0" remains.
    spent = out["agents", "action_mask"].reshape(3, 2, k1, 2, codes)
    assert not spent[..., 1, :].any() and not spent[..., 0, 1:].any() and spent[..., 0, 0].any()


def test_benchmarl_task_with_tokens(world) -> None:
    pytest.importorskip("benchmarl.environments", reason="BenchMARL: pip install benchmarl==1.5.2 --no-deps")
    from coopvln_env.integrations.benchmarl import task

    t = task(world_obj=world, max_steps=5, message_source="token", vocab_size=V, message_tokens=T)
    env = t.get_env_fun(num_envs=2, continuous_actions=False, seed=0, device="cpu")()
    n = 2 * (env.core.max_candidates + 1) * V**T
    assert t.action_mask_spec(env)["agents", "action_mask"].shape == (2, n)
    assert t.action_spec(env)["agents", "action"].space.n == n


def _rllib_received(core, flat: np.ndarray) -> np.ndarray:
    """The (partners, T) ids held one-hot in one RLlib observation vector (V where none arrived)."""
    from coopvln_env.integrations.batched import FlatLayout

    ((_, start, stop, _, classes),) = [
        f for f in FlatLayout.of(core, joint=False).fields if f[0] == "message_ids"
    ]
    hot = np.asarray(flat)[start:stop].reshape(-1, T, classes)
    return np.where(hot.any(-1), hot.argmax(-1), classes)


def _rllib_path(world, vectorized: bool, **options):
    """``(core, reset, step)`` of one RLlib env path with tokens, as lists of per-slot dicts (2 slots
    vectorized, 1 for the one-episode env)."""
    from coopvln_env.integrations.rllib import CoopVLNMultiAgentEnv, CoopVLNVectorMultiAgentEnv

    config = {"world_obj": world, "message_source": "token", "vocab_size": V, "message_tokens": T, **options}
    if vectorized:
        env = CoopVLNVectorMultiAgentEnv(2, config, seed=0)

        def step(actions):
            obs, _, _, _, infos = env.step(actions)
            return obs, infos

        return env.core, lambda: env.reset(seed=0)[0], step
    one = CoopVLNMultiAgentEnv(config)

    def step_one(actions):
        obs, _, _, _, infos = one.step(actions[0])
        return [obs], [infos]

    return one.par_env.core, lambda: [one.reset(seed=0)[0]], step_one


def test_rllib_dict_action_and_mask_follow_rllibs_logits(world) -> None:
    pytest.importorskip("ray.rllib")
    from ray.rllib.utils.spaces.space_utils import flatten_space as rllib_flatten_space

    from coopvln_env.integrations.rllib import CoopVLNMultiAgentEnv, CoopVLNVectorMultiAgentEnv

    config = {"world_obj": world, "message_source": "token", "vocab_size": V, "message_tokens": T}
    one, vec = CoopVLNMultiAgentEnv(config), CoopVLNVectorMultiAgentEnv(2, config, seed=0)
    k1 = one.par_env.core.max_candidates + 1
    action = one.action_space["agent_0"]
    assert action == vec.single_action_space["agent_0"] == one.par_env.action_space("agent_0")
    assert one.observation_space == vec.single_observation_space
    # RLlib's distribution reads the Dict's parts in this order; the mask lies over its logits.
    parts = rllib_flatten_space(action)
    assert parts == [spaces.MultiDiscrete([V] * T), spaces.Discrete(k1), spaces.Discrete(2)]
    assert one.observation_space["agent_0"]["action_mask"].shape == (T * V + k1 + 2,)
    raw, _ = one.par_env.reset(seed=0)
    obs, _ = one.reset(seed=0)  # the same episode
    mask = obs["agent_0"]["action_mask"]
    assert (mask[: T * V] == 1).all()  # a send is possible: every id of every token
    move_send = np.concatenate([raw["agent_0"]["move_mask"], raw["agent_0"]["send_mask"]])
    np.testing.assert_array_equal(mask[T * V :], move_send)


@pytest.mark.parametrize("vectorized", [False, True], ids=["one_episode", "vectorized"])
def test_rllib_ids_arrive_unchanged_one_step_later_within_budget(world, vectorized) -> None:
    pytest.importorskip("ray.rllib")
    core, reset, step = _rllib_path(world, vectorized, budget=1, max_steps=6)
    k1 = core.max_candidates + 1

    def walk(o) -> int:  # the first legal move (a candidate before STOP, the last)
        return int(np.flatnonzero(o["action_mask"][T * V : T * V + k1])[0])

    def action(o, send: int, ids) -> dict:
        return {"move": walk(o), "send": send, "message": np.asarray(ids, dtype=np.int64)}

    obs = reset()
    for o in obs:
        assert (_rllib_received(core, o["agent_1"]["observations"]) == V).all()  # nothing yet
    sent = [[3, 1], [0, 4]][: len(obs)]  # one message per slot: slots do not mix
    obs, infos = step(
        [
            {"agent_0": action(o["agent_0"], 1, ids), "agent_1": action(o["agent_1"], 0, [4, 4])}
            for o, ids in zip(obs, sent)
        ]
    )
    spent_ids = np.tile(np.eye(V)[0], T)  # per token: id 0 only
    for o, info, ids in zip(obs, infos, sent):
        assert info["agent_0"]["transmitted"] and not info["agent_1"]["transmitted"]
        assert _rllib_received(core, o["agent_1"]["observations"]).tolist() == [ids]
        assert _rllib_received(core, o["agent_0"]["observations"]).tolist() == [[V] * T]  # unsent
        # agent_0's budget (1) is spent: no send, and its tokens are moot (id 0 only).
        mask = o["agent_0"]["action_mask"]
        assert mask[-2:].tolist() == [1, 0] and mask[: T * V].tolist() == spent_ids.tolist()
        assert (o["agent_1"]["action_mask"][: T * V] == 1).all()
    # Over budget, agent_0's send is blocked and nothing arrives; agent_1's goes out.
    obs, infos = step(
        [
            {"agent_0": action(o["agent_0"], 1, [2, 2]), "agent_1": action(o["agent_1"], 1, [1, 3])}
            for o in obs
        ]
    )
    for o, info in zip(obs, infos):
        assert info["agent_0"]["send_blocked"] and not info["agent_0"]["transmitted"]
        assert _rllib_received(core, o["agent_1"]["observations"]).tolist() == [[V] * T]
        assert _rllib_received(core, o["agent_0"]["observations"]).tolist() == [[1, 3]]


def test_rllib_module_chosen_ids_reach_the_partner(world) -> None:
    """Through RLlib's own sampling: the ids the masked module picks arrive at the partner one
    step later whenever the send went out, and it never picks a send without budget."""
    pytest.importorskip("ray.rllib")
    from coopvln_env.integrations.rllib import CoopVLNEnvRunner, ppo_config

    options = {"message_source": "token", "vocab_size": V, "message_tokens": T, "budget": 2, "max_steps": 6}
    config = ppo_config({"world_obj": world, **options}, num_envs=4).env_runners(num_env_runners=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        runner = CoopVLNEnvRunner(config=config)
    core = runner.env.core
    delivered = silent = 0
    for episode in runner.sample(num_timesteps=4 * 3 * 6):
        agents = episode.agent_episodes
        for sender, receiver in (("agent_0", "agent_1"), ("agent_1", "agent_0")):
            s, r = agents[sender], agents[receiver]
            acts, infos, seen = s.get_actions(), s.get_infos(), r.get_observations()["observations"]
            assert not any(i["send_blocked"] for i in infos)
            for t in range(min(len(s), len(r))):  # both agents start with the slot's episode
                got = _rllib_received(core, seen[t + 1]).tolist()
                if infos[t + 1]["transmitted"]:
                    assert got == [acts["message"][t].tolist()]
                    delivered += 1
                else:
                    assert got == [[V] * T]
                    silent += 1
    runner.stop()
    assert delivered and silent


def test_a_continuous_message_is_still_refused_by_the_adapters(world) -> None:
    from coopvln_env.integrations import flat_discrete_env
    from coopvln_env.integrations.batched import make_core

    with pytest.raises(ConfigError, match='"observation" or "token"'):
        make_core(2, world_obj=world, message_source="action")
    with pytest.raises(ConfigError, match='"observation" or "token"'):
        flat_discrete_env(world_obj=world, message_source="action")
