"""The PettingZoo environment: API conformance, determinism, spaces, illegal actions, dynamics."""

from __future__ import annotations

import warnings
from types import SimpleNamespace

import numpy as np
import pytest
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, parallel_seed_test, state_test
from pettingzoo.utils.conversions import parallel_to_aec

import coopvln_env
from coopvln_env.errors import ActionError, ConfigError
from coopvln_env.pettingzoo_env import CoopVLNParallelEnv

OBS_KEYS = {
    "view", "candidates", "candidate_angles", "move_mask", "send_mask", "instruction", "instruction_mask",
    "message", "message_from", "budget_left", "step_fraction",
}  # fmt: skip
PRIVILEGED = ("goal", "distance", "path", "target", "teacher", "oracle", "success")


# ------------------------------------------------------------------ PettingZoo's own harness
# Every combination of the options that change the spaces, on the corridor (cheap); the larger
# worlds get the default, each option flipped at least once, and the absorbing mode.
SPACE_OPTIONS = [
    {"obs_mode": obs_mode, "message_source": source, "include_panorama": panorama, "num_agents": n}
    for obs_mode in ("features", "indices")
    for source in ("action", "observation")
    for panorama in (False, True)
    for n in (2, 3)
]
LARGE_WORLD_OPTIONS = [
    {},
    {"absorbing": True},
    {"num_agents": 3, "budget": None},
    {"message_source": "observation", "obs_mode": "indices", "include_panorama": True},
]
HARNESS_CASES = [("corridor", o) for o in [*SPACE_OPTIONS, {"absorbing": True}, {"budget": None}]] + [
    (w, o) for w in ("default_procedural", "real") for o in LARGE_WORLD_OPTIONS
]


def _case_id(case) -> str:
    world, options = case
    return "-".join([world, *(f"{k}={v}" for k, v in options.items())])


@pytest.fixture(params=HARNESS_CASES, ids=[_case_id(c) for c in HARNESS_CASES])
def make_env(request):
    """A factory of val_unseen ParallelEnvs for one (world, options) case of HARNESS_CASES."""
    world_name, options = request.param
    world = request.getfixturevalue(f"{world_name}_world")
    return lambda: CoopVLNParallelEnv(world, split="val_unseen", **options)


@pytest.fixture(params=["corridor", "default_procedural", "real"])
def world(request):
    return request.getfixturevalue(f"{request.param}_world")


def test_pettingzoo_api(make_env):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        parallel_api_test(make_env(), num_cycles=200)
        api_test(parallel_to_aec(make_env()), num_cycles=50)


def test_pettingzoo_state_test(make_env):
    """state() lies in state_space at every step, for the parallel and the AEC form."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        state_test(parallel_to_aec(make_env()), make_env(), num_cycles=100)


def test_state_space_bounds_are_tight(corridor_world):
    """The bounds are the real ones (not +-inf): a state outside them is refused by the space."""
    env = CoopVLNParallelEnv(corridor_world, split="val_unseen", budget=2, max_steps=6)
    env.reset(seed=0)
    n = len(env.possible_agents)
    assert env.state_space.high.tolist() == [corridor_world.num_nodes - 1] * n + [35] * n + [2] * n + [6] * n
    assert env.state_space.contains(env.state())
    assert not env.state_space.contains(env.state() + env.state_space.high + 1)


def test_pettingzoo_seed_test(make_env):
    # parallel_seed_test stops at the first agent that terminates or truncates, i.e. within the
    # first episode; test_multi_step_determinism_across_resets below covers many episodes.
    parallel_seed_test(make_env, num_cycles=200)


@pytest.mark.parametrize("world_name", ["corridor", "default_procedural"])
def test_pettingzoo_max_cycles_test(request, world_name):
    """``max_steps`` is this env's ``max_cycles``: every agent is truncated after that many steps."""
    world = request.getfixturevalue(f"{world_name}_world")

    def parallel_env(max_cycles):
        # absorbing=True: an agent that stops early stays until all are done, as the harness's
        # median-count check assumes. The harness samples unseeded random moves (STOP is one of
        # 16): seeding the space (one object shared by all agents) makes them the same on every
        # run, and with this seed not every agent stops before step 4.
        env = CoopVLNParallelEnv(world, split="val_unseen", max_steps=max_cycles, absorbing=True)
        env.action_space(env.possible_agents[0]).seed(101)
        return env

    max_cycles_test(
        SimpleNamespace(
            parallel_env=parallel_env, env=lambda max_cycles: parallel_to_aec(parallel_env(max_cycles))
        )
    )


def _rollout(env, seed, steps):
    rng = np.random.default_rng(seed)
    out = []
    obs, infos = env.reset(seed=seed)
    out.append((obs, infos))
    for _ in range(steps):
        acts = {a: env.action_space(a).sample() for a in env.agents}
        for a in acts:
            acts[a]["move"] = int(rng.integers(0, 16))
        res = env.step(acts)
        out.append(res)
        if not env.agents:
            out.append(env.reset())
    return out


def _equal(x, y):
    if isinstance(x, dict):
        return x.keys() == y.keys() and all(_equal(x[k], y[k]) for k in x)
    if isinstance(x, (tuple, list)):
        return len(x) == len(y) and all(_equal(a, b) for a, b in zip(x, y))
    if isinstance(x, np.ndarray):
        return x.dtype == y.dtype and np.array_equal(x, y)
    return x == y


def test_multi_step_determinism_across_resets(world):
    """400 steps across several resets, same seeds -> the same trajectory; another seed differs.

    Kept beside the harness: ``parallel_seed_test`` stops at the first finished agent (one
    episode, never a reset) and never checks that a different seed changes anything.
    """
    a = CoopVLNParallelEnv(world, split="val_unseen")
    b = CoopVLNParallelEnv(world, split="val_unseen")
    for env in (a, b):
        for ag in env.possible_agents:
            env.action_space(ag).seed(7)
    ra, rb = _rollout(a, 3, 400), _rollout(b, 3, 400)
    assert sum(1 for r in ra if len(r) == 2) > 5  # the rollout crossed several resets
    assert _equal(ra, rb)
    c = CoopVLNParallelEnv(world, split="val_unseen")
    for ag in c.possible_agents:
        c.action_space(ag).seed(7)
    assert not _equal(ra, _rollout(c, 4, 400))


def test_spaces_are_shared_and_observations_fit(corridor_world):
    """What the harness leaves out: one space object for all agents, the exact keys and dtypes,
    no privileged field. (It checks that each agent's space is cached and holds its observations.)"""
    env = CoopVLNParallelEnv(corridor_world, split="val_unseen", include_panorama=True)
    assert env.observation_space("agent_0") is env.observation_space("agent_1")
    assert env.action_space("agent_0") is env.action_space("agent_1")
    obs, _ = env.reset(seed=0)
    space = env.observation_space("agent_0")
    assert set(obs["agent_0"]) == OBS_KEYS | {"panorama", "panorama_angles"}
    for key, value in obs["agent_0"].items():
        assert value.dtype == space[key].dtype and value.shape == space[key].shape, key
        assert not any(word in key for word in PRIVILEGED), key
    assert obs["agent_0"]["move_mask"].dtype == np.int8 and obs["agent_0"]["move_mask"][-1] == 1


def test_unknown_options_are_errors(corridor_world):
    with pytest.raises(ConfigError, match="unknown environment option"):
        CoopVLNParallelEnv(corridor_world, bugdet=3)
    with pytest.raises(ConfigError, match="budget"):
        CoopVLNParallelEnv(corridor_world, budget=-1)
    with pytest.raises(ConfigError, match="unknown split"):
        CoopVLNParallelEnv(corridor_world, split="test")
    with pytest.raises(ConfigError, match="unknown environment id"):
        coopvln_env.make("coopvln-v9")


def _act(env, **override):
    base = {"move": env.core.STOP, "send": 0, "message": np.zeros(env.core.msg_dim, np.float32)}
    return {a: {**base, **override.get(a, {})} for a in env.agents}


@pytest.mark.parametrize(
    "bad, field",
    [
        ({"move": 99}, "move"),
        ({"move": -1}, "move"),
        ({"send": 2}, "send"),
        ({"move": 1.5}, "move"),
        ({"message": np.full(512, np.nan, np.float32)}, "message"),
        ({"message": np.zeros(3, np.float32)}, "message"),
        ({"message": np.full(512, np.inf, np.float32)}, "message"),
    ],
)
def test_actions_outside_the_space_name_agent_and_field(corridor_world, bad, field):
    env = CoopVLNParallelEnv(corridor_world, split="val_unseen")
    env.reset(seed=0)
    with pytest.raises(ActionError, match=f"agent_1.*'{field}'"):
        env.step(_act(env, agent_1=bad))


def test_malformed_action_containers(corridor_world):
    env = CoopVLNParallelEnv(corridor_world, split="val_unseen")
    env.reset(seed=0)
    with pytest.raises(ActionError, match="no action for live agent agent_1"):
        env.step({"agent_0": _act(env)["agent_0"]})
    with pytest.raises(ActionError, match="agent_0: action must be a dict"):
        env.step({"agent_0": 3, "agent_1": _act(env)["agent_1"]})
    with pytest.raises(ActionError, match="agent_0: action needs fields.*missing \\['message'\\]"):
        env.step({"agent_0": {"move": 0, "send": 0}, "agent_1": _act(env)["agent_1"]})
    with pytest.raises(ActionError, match="unknown agent 'agent_7'"):
        env.step({**_act(env), "agent_7": {}})


def test_masked_move_stays_or_raises(corridor_world):
    env = CoopVLNParallelEnv(corridor_world, split="val_unseen")
    obs, infos = env.reset(seed=0)
    masked = int(np.flatnonzero(obs["agent_0"]["move_mask"] == 0)[0])
    before = infos["agent_0"]["viewpoint"]
    _, rew, term, _, infos = env.step(_act(env, agent_0={"move": masked}, agent_1={"move": 0}))
    assert (
        infos["agent_0"]["illegal_move"] and infos["agent_0"]["viewpoint"] == before and rew["agent_0"] == 0.0
    )
    assert not infos["agent_1"]["illegal_move"] and not term["agent_0"]
    strict = CoopVLNParallelEnv(corridor_world, split="val_unseen", illegal_move="raise")
    strict.reset(seed=0)
    with pytest.raises(ActionError, match="agent_0.*'move'.*masked"):
        strict.step(_act(strict, agent_0={"move": masked}, agent_1={"move": 0}))


def test_messages_arrive_next_step_with_sender_and_budget_is_enforced(corridor_world):
    env = CoopVLNParallelEnv(corridor_world, split="val_unseen", budget=1)
    obs, _ = env.reset(seed=0, options={"episode_index": 0})
    assert obs["agent_1"]["message_from"].tolist() == [0] and not obs["agent_1"]["message"].any()
    payload = np.arange(512, dtype=np.float32)
    obs, _, _, _, infos = env.step(
        _act(env, agent_0={"move": 0, "send": 1, "message": payload}, agent_1={"move": 0})
    )
    assert infos["agent_0"]["transmitted"] and infos["agent_0"]["transmissions_used"] == 1
    assert obs["agent_1"]["message_from"].tolist() == [1] and np.array_equal(
        obs["agent_1"]["message"], payload
    )
    assert not obs["agent_0"]["message"].any()  # a sender does not hear itself
    assert obs["agent_0"]["send_mask"].tolist() == [1, 0] and obs["agent_0"]["budget_left"][0] == 0.0
    obs, _, _, _, infos = env.step(
        _act(env, agent_0={"move": 0, "send": 1, "message": payload}, agent_1={"move": 0})
    )
    assert infos["agent_0"]["send_blocked"] and not infos["agent_0"]["transmitted"]
    assert obs["agent_1"]["message_from"].tolist() == [0] and not obs["agent_1"]["message"].any()


def test_three_agents_average_messages(corridor_world):
    env = CoopVLNParallelEnv(corridor_world, split="val_unseen", num_agents=3, budget=None)
    env.reset(seed=0, options={"episode_index": 0})
    m0, m1 = np.full(512, 2.0, np.float32), np.full(512, 4.0, np.float32)
    obs, *_ = env.step(
        _act(
            env,
            agent_0={"move": 0, "send": 1, "message": m0},
            agent_1={"move": 0, "send": 1, "message": m1},
            agent_2={"move": 0},
        )
    )
    assert obs["agent_2"]["message_from"].tolist() == [1, 1] and np.allclose(obs["agent_2"]["message"], 3.0)
    assert obs["agent_0"]["message_from"].tolist() == [1, 0] and np.allclose(obs["agent_0"]["message"], 4.0)


def test_pairing_starts_and_teacher_reaches_the_goal(corridor_world):
    env = CoopVLNParallelEnv(corridor_world, split="val_unseen")
    _, infos = env.reset(options={"episode_index": 0})  # path vp0..vp5: agent_1 starts at floor(5/2) = vp2
    assert env.viewpoint_id(infos["agent_0"]["viewpoint"]) == ("line", "vp0")
    assert env.viewpoint_id(infos["agent_1"]["viewpoint"]) == ("line", "vp2")
    total = {a: 0.0 for a in env.agents}
    last, ended = {}, {}
    while env.agents:
        acts = {
            a: {"move": env.oracle.teacher_action(a), "send": 0, "message": np.zeros(512, np.float32)}
            for a in env.agents
        }
        _, rew, term, trunc, infos = env.step(acts)
        for a, r in rew.items():
            total[a] += r
        last.update(infos)
        ended.update({a: t for a, t in term.items() if t})
    assert (
        last["agent_0"]["success"]
        and last["agent_1"]["success"]
        and ended == {"agent_0": True, "agent_1": True}
    )
    assert total["agent_0"] == pytest.approx(10.0 + 2.0) and total["agent_1"] == pytest.approx(6.0 + 2.0)
    trajs = {t["agent"]: [v for v, _, _ in t["trajectory"]] for t in env.trajectories()}
    assert trajs["agent_0"] == [f"vp{i}" for i in range(6)] and trajs["agent_1"] == [
        "vp2",
        "vp3",
        "vp4",
        "vp5",
    ]


def test_truncation_and_absorbing(corridor_world):
    env = CoopVLNParallelEnv(corridor_world, split="val_unseen", max_steps=3, absorbing=True)
    env.reset(options={"episode_index": 0})
    _, _, term, trunc, _ = env.step(_act(env, agent_0={"move": 0}))  # agent_1 stops at once
    assert env.agents == ["agent_0", "agent_1"] and not term["agent_1"]  # held until everyone is done
    obs, rew, term, trunc, _ = env.step(_act(env, agent_0={"move": 0}))
    assert obs["agent_1"]["move_mask"].tolist() == [0] * 15 + [1] and rew["agent_1"] == 0.0
    _, _, term, trunc, _ = env.step(_act(env, agent_0={"move": 0}))
    assert trunc["agent_0"] and not term["agent_0"] and term["agent_1"] and env.agents == []


def test_real_teacher_succeeds_on_every_val_episode(real_world):
    """The oracle's next hop is valid everywhere: following it gives SR 1 for both agents."""
    from coopvln_env.core import EnvConfig, VectorCoopVLN

    core = VectorCoopVLN(
        real_world,
        num_envs=len(real_world.episodes("val_unseen")),
        config=EnvConfig(split="val_unseen", autoreset=False),
    )
    core.reset(options={"episode_indices": np.arange(core.num_envs)})
    while core.active.any():
        _, _, _, _, info = core.step(
            {
                "move": core.oracle.teacher_moves(),
                "send": np.zeros((core.num_envs, 2), int),
                "message": np.zeros((core.num_envs, 2, 512), np.float32),
            }
        )
    assert info["success"].all() and (info["step"] <= 8).all()


def test_vector_core_rejects_bad_batched_actions(corridor_world):
    from coopvln_env.core import EnvConfig, VectorCoopVLN

    core = VectorCoopVLN(corridor_world, num_envs=2, config=EnvConfig(split="val_unseen"))
    core.reset(seed=0)
    ok = {
        "move": np.zeros((2, 2), int),
        "send": np.zeros((2, 2), int),
        "message": np.zeros((2, 2, 512), np.float32),
    }
    with pytest.raises(ActionError, match="missing \\['message'\\], unexpected \\['msg'\\]"):
        core.step({"move": ok["move"], "send": ok["send"], "msg": ok["message"]})
    with pytest.raises(ActionError, match="'move' must have shape \\(2, 2\\)"):
        core.step({**ok, "move": np.zeros(4, int)})
    bad = ok["message"].copy()
    bad[1, 0, 3] = np.nan
    with pytest.raises(ActionError, match="agent_0 \\(env 1\\): action field 'message' holds NaN"):
        core.step({**ok, "message": bad})
    with pytest.raises(ActionError, match="agent_1 \\(env 0\\): action field 'send'"):
        core.step({**ok, "send": np.array([[0, 3], [0, 0]])})


def test_huge_but_finite_messages_are_legal(corridor_world):
    """The fast finiteness test overflows on huge payloads; the exact test must then accept them."""
    from coopvln_env.core import EnvConfig, VectorCoopVLN

    core = VectorCoopVLN(corridor_world, num_envs=2, config=EnvConfig(split="val_unseen", budget=None))
    core.reset(seed=0)
    big = np.full((2, 2, 512), 3e38, np.float32)
    obs, *_ = core.step({"move": np.zeros((2, 2), int), "send": np.ones((2, 2), int), "message": big})
    assert np.all(obs["message"] == np.float32(3e38))


def test_core_infos_cannot_move_agents(corridor_world):
    """Infos are read-only: writing ``infos["viewpoint"]`` must not teleport agents (issue 12)."""
    from coopvln_env.core import EnvConfig, VectorCoopVLN

    core = VectorCoopVLN(corridor_world, num_envs=2, config=EnvConfig(split="val_unseen"))
    _, infos = core.reset(seed=0)
    _, _, _, _, step_infos = core.step(
        {
            "move": np.zeros((2, 2), int),
            "send": np.zeros((2, 2), int),
            "message": np.zeros((2, 2, 512), np.float32),
        }
    )
    for info in (infos, step_infos):
        for key, value in info.items():
            with pytest.raises(ValueError, match="read-only"):
                value[...] = 0
                pytest.fail(f"infos[{key!r}] is writable")
    before = core.node.copy()
    assert np.array_equal(step_infos["viewpoint"].reshape(-1), before)
