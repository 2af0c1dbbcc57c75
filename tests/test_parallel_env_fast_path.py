"""The ParallelEnv's step skips the core's batched packaging (``VectorCoopVLN._transition`` and
``_info_values`` instead of ``step``): it must still be the core's step, agent for agent.

Each test drives the ParallelEnv and a vector core (E = 1, and E = 4 with the episode in env 0
and other actions in envs 1-3) on the same episode with the same actions, and compares every
observation array (values, dtype, shape, key order), reward, flag and info exactly.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from coopvln_env.core.config import EnvConfig
from coopvln_env.core.vector_env import VectorCoopVLN
from coopvln_env.pettingzoo_env import AGENT_INFO_KEYS, CoopVLNParallelEnv

MSG_DIM = 8  # small messages: the values still travel through every message path

CONFIGS = {
    "default": {},
    "three_agents": {"num_agents": 3},
    "leader_instruction": {"instruction_access": "leader"},
    "talk_round": {"talk_rounds": 1},
    "direct_three": {"addressing": "direct", "num_agents": 3},
    "direct_pair": {"addressing": "direct"},
    "tokens": {"message_source": "token", "message_tokens": 2},
    "absorbing": {"absorbing": True},
    "finished_can_send": {"finished_can_send": True, "num_agents": 3},
    "observation_messages": {"message_source": "observation"},
    "indices_panorama": {"obs_mode": "indices", "include_panorama": True, "angle_feat_size": 8},
    "unlimited_budget": {"budget": None},
}


def _batch(rng: np.random.Generator, core: VectorCoopVLN) -> dict[str, np.ndarray]:
    """Uniform batched actions over the whole move space (masked moves stay), random sends."""
    e, n, k = core.num_envs, core.num_agents, core.max_candidates
    batch = {"move": rng.integers(0, k + 1, (e, n)), "send": rng.integers(0, 2, (e, n))}
    if "message" in core.action_checker.fields:
        if core.vocab_size is None:
            batch["message"] = rng.standard_normal((e, n, core.msg_dim)).astype(np.float32)
        else:
            batch["message"] = rng.integers(0, core.vocab_size, (e, n, core.msg_dim))
    if "to" in core.action_checker.fields:
        batch["to"] = rng.integers(0, 2, (e, n, n)).astype(np.int8)
    return batch


def _agent_action(batch: dict[str, np.ndarray], i: int) -> dict:
    """Env 0's action of agent ``i`` as a per-agent dict (moves and sends as Python ints)."""
    act = {f: v[0, i] for f, v in batch.items()}
    act["move"], act["send"] = int(act["move"]), int(act["send"])
    return act


def _idle(batch: dict[str, np.ndarray], i: int, stop: int) -> None:
    """What the ParallelEnv hands the core for a removed agent: STOP, silent, zeros."""
    batch["move"][0, i] = stop
    batch["send"][0, i] = 0
    for f in ("message", "to"):
        if f in batch:
            batch[f][0, i] = 0


def _assert_same_observations(pobs: dict, cobs: dict, where: str, index: dict, ordered: bool) -> None:
    for a, o in pobs.items():
        # A core reusing its arrays lists its buffers first; a fresh one keys as the ParallelEnv.
        assert (list(o) == list(cobs)) if ordered else (sorted(o) == sorted(cobs)), f"{where} {a}: keys"
        for key, value in cobs.items():
            mine, theirs = o[key], value[0, index[a]]
            assert type(mine) is np.ndarray, f"{where} {a} {key}: a {type(mine).__name__}"
            assert mine.dtype == theirs.dtype and mine.shape == theirs.shape, f"{where} {a} {key}"
            assert mine.tobytes() == theirs.tobytes(), f"{where} {a} {key}: {mine} != {theirs}"  # bit for bit


def _assert_same_infos(pinfo: dict, cinfo: dict, where: str, index: dict) -> None:
    for a, info in pinfo.items():
        i = index[a]
        expected = {k: cinfo[k][0, i].item() for k in AGENT_INFO_KEYS}
        expected["finished"] = not cinfo["active"][0, i]
        assert info.keys() == expected.keys(), where
        for k, v in expected.items():
            assert type(info[k]) is type(v) and info[k] == v, f"{where} {a} info {k}: {info[k]!r} != {v!r}"


def _episode(world, options: dict, num_envs: int, seed: int):
    """Run one episode in both; returns the ParallelEnv (for its records) and the core's infos."""
    env = CoopVLNParallelEnv(world, split="train", msg_dim=MSG_DIM, **options)
    core = VectorCoopVLN(
        world, num_envs=num_envs, config=EnvConfig(split="train", msg_dim=MSG_DIM, autoreset=False, **options)
    )
    core.reuse_observations = num_envs > 1  # E = 1 hands out fresh arrays, as the ParallelEnv's core
    index = {a: i for i, a in enumerate(env.possible_agents)}
    episode = seed % len(core.episodes)
    pobs, pinfo = env.reset(options={"episode_index": episode})
    cobs, cinfo = core.reset(options={"episode_indices": [episode] * num_envs})
    fresh = not core.reuse_observations
    _assert_same_observations(pobs, cobs, "reset", index, fresh)
    _assert_same_infos(pinfo, cinfo, "reset", index)
    rng = np.random.default_rng(seed)
    infos, flags = [cinfo], {}
    absorbing = options.get("absorbing", False)
    for t in range(200):
        if not env.agents:
            break
        batch = _batch(rng, core)
        for a, i in index.items():
            if a not in env.agents:
                _idle(batch, i, core.STOP)
        actions = {a: _agent_action(batch, index[a]) for a in env.agents}
        pobs, prew, pterm, ptrunc, pinfo = env.step(actions)
        cobs, crew, cterm, ctrunc, cinfo = core.step(batch)
        infos.append(cinfo)
        where = f"step {t}"
        _assert_same_observations(pobs, cobs, where, index, fresh)
        _assert_same_infos(pinfo, cinfo, where, index)
        for a in pobs:
            i = index[a]
            assert type(prew[a]) is float, f"{where} {a} reward type"
            assert np.float32(prew[a]).tobytes() == crew[0, i].tobytes(), f"{where} {a} reward"
            if cterm[0, i] or ctrunc[0, i]:
                flags.setdefault(a, (bool(cterm[0, i]), bool(ctrunc[0, i])))
            if absorbing and cinfo["active"][0].any():
                assert not pterm[a] and not ptrunc[a], f"{where} {a}: absorbing holds the flags"
            else:
                assert (pterm[a], ptrunc[a]) == flags.get(a, (False, False)), f"{where} {a} flags"
        still = [a for a in env.possible_agents if cinfo["active"][0, index[a]]]
        if absorbing:
            assert env.agents == (env.possible_agents if still else []), where
        else:
            assert env.agents == still, where
    else:
        pytest.fail("the episode did not end")
    return env, core, infos


@pytest.mark.parametrize("num_envs", [1, 4])
@pytest.mark.parametrize("name", list(CONFIGS))
def test_parallel_env_step_is_the_vector_cores_step(tiny_world, name, num_envs) -> None:
    for seed in range(3):
        _episode(tiny_world, CONFIGS[name], num_envs, seed)


@pytest.mark.parametrize("name", ["default", "talk_round", "direct_three", "finished_can_send"])
def test_trajectories_and_sends_follow_the_cores_infos(tiny_world, name) -> None:
    """One trajectory entry per viewpoint change of an active agent; one send per transmission."""
    for seed in range(3):
        env, core, infos = _episode(tiny_world, CONFIGS[name], 1, seed)
        names = tiny_world.viewpoint_names
        for i, a in enumerate(env.possible_agents):
            expected, last = [], None
            for info in infos:
                node = int(info["viewpoint"][0, i])
                if node != last:
                    h, e = core.heading_of(int(info["view_index"][0, i]))
                    expected.append([names[node], h, e])
                last = node
            assert env.trajectories()[i]["trajectory"] == expected, f"seed {seed} {a}"
            sent = sum(bool(info["transmitted"][0, i]) for info in infos[1:])
            assert len(env.sends(a)) == sent, f"seed {seed} {a}"


@pytest.mark.parametrize("name", ["default", "three_agents", "direct_pair", "tokens", "indices_panorama"])
def test_observations_stay_valid_and_no_writable_array_is_handed_out_twice(tiny_world, name) -> None:
    env = CoopVLNParallelEnv(tiny_world, split="train", msg_dim=MSG_DIM, **CONFIGS[name])
    rng = np.random.default_rng(0)
    kept, snapshots = [], []
    obs, _ = env.reset(seed=1)
    while True:
        kept.append(obs)
        snapshots.append({a: {k: v.copy() for k, v in o.items()} for a, o in obs.items()})
        if not env.agents:
            break
        actions = {}
        for a in env.agents:
            space = env.action_space(a)
            space.seed(int(rng.integers(1 << 30)))
            act = space.sample()
            act["move"] = int(rng.choice(np.flatnonzero(obs[a]["move_mask"])))
            actions[a] = act
        obs, *_ = env.step(actions)
    writable = [v for o in kept for per_agent in o.values() for v in per_agent.values() if v.flags.writeable]
    for j, v in enumerate(writable):  # handed out once: no other handed-out array shares its memory
        for w in writable[j + 1 :]:
            assert not np.shares_memory(v, w)
    for o, snap in zip(kept, snapshots):
        for a in o:
            for k in o[a]:
                np.testing.assert_array_equal(o[a][k], snap[a][k], err_msg=f"{a} {k} changed later")


def test_action_value_forms_give_the_same_episode(tiny_world) -> None:
    """Python ints (the fast path), numpy ints, whole floats, 0-d arrays and lists step alike."""
    forms = {
        "int": lambda v: int(v),
        "numpy_int": lambda v: np.int64(v),
        "float": lambda v: float(v),
        "zero_d": lambda v: np.array(v, dtype=np.int32),
    }
    results = {}
    for form, cast in forms.items():
        env = CoopVLNParallelEnv(tiny_world, split="train", msg_dim=MSG_DIM, addressing="direct")
        rng = np.random.default_rng(5)
        obs, _ = env.reset(seed=2)
        trace = []
        while env.agents:
            actions = {}
            for a in env.agents:
                msg = rng.standard_normal(MSG_DIM).astype(np.float32)
                actions[a] = {
                    "move": cast(rng.integers(0, env.core.STOP + 1)),
                    "send": cast(rng.integers(0, 2)),
                    "message": msg.tolist() if form == "float" else msg,
                    "to": [1, 0] if form == "float" else np.array([1, 0], np.int8),
                }
            obs, rew, term, trunc, info = env.step(actions)
            trace.append(
                (rew, term, trunc, info, {a: {k: v.tolist() for k, v in o.items()} for a, o in obs.items()})
            )
        results[form] = trace
    for form, trace in results.items():
        assert trace == results["int"], form


# ---------------------------------------------------------------- the plain-action check
# ``_plain_actions`` checks the common per-agent form (Python int move and send, a float32 (M,)
# message) with plain comparisons and hands anything else to the batched checker. It must never
# accept what the checker refuses, and what it accepts must be what the checker returns.

# The accepted forms are drawn most often, so that many examples take the plain check.
_VALUE_FORMS = ("int",) * 10 + ("bool", "numpy_int", "float", "out_of_range", "negative")
_MESSAGE_FORMS = ("float32",) * 10 + ("float64", "list", "nan", "inf", "short", "missing")


def _value(form: str, v: int, high: int):
    return {
        "int": v,
        "bool": bool(v % 2),
        "numpy_int": np.int64(v),
        "float": float(v),
        "out_of_range": high + 1,
        "negative": -1,
    }[form]


def _message(form: str, rng: np.random.Generator):
    m = rng.standard_normal(MSG_DIM).astype(np.float32)
    if form == "float64":
        return m.astype(np.float64)
    if form == "list":
        return m.tolist()
    if form in ("nan", "inf"):
        m[rng.integers(MSG_DIM)] = np.nan if form == "nan" else np.inf
    if form == "short":
        return m[:-1]
    return m


def _checked_by_the_batch(env: CoopVLNParallelEnv, actions: object):
    try:
        return env.core.action_checker.check(env._batch_actions(actions))
    except Exception as error:  # the checker's verdict: an ActionError (tested elsewhere)
        return error


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    data=st.data(),
    live=st.sampled_from([(0, 1), (0,), (1,)]),
    with_message=st.booleans(),
)
def test_the_plain_check_accepts_only_what_the_batched_checker_returns_the_same(
    tiny_world, data, live, with_message
) -> None:
    options = {} if with_message else {"message_source": "observation"}
    env = CoopVLNParallelEnv(tiny_world, split="train", msg_dim=MSG_DIM, **options)
    env.reset(seed=0)
    env.agents = [env.possible_agents[i] for i in live]  # as after a partner finished
    rng = np.random.default_rng(data.draw(st.integers(0, 2**16)))
    k = env.core.max_candidates
    actions: dict = {}
    for a in env.possible_agents:
        presence = data.draw(st.sampled_from(["action", "action", "absent", "none"]), label=f"{a} presence")
        if presence == "absent":
            continue
        if presence == "none":
            actions[a] = None
            continue
        act = {
            "move": _value(data.draw(st.sampled_from(_VALUE_FORMS)), int(rng.integers(k + 1)), k),
            "send": _value(data.draw(st.sampled_from(_VALUE_FORMS)), int(rng.integers(2)), 1),
        }
        if with_message:
            form = data.draw(st.sampled_from(_MESSAGE_FORMS))
            if form != "missing":
                act["message"] = _message(form, rng)
        actions[a] = act
    if data.draw(st.sampled_from([False] * 4 + [True]), label="unknown agent"):
        actions["agent_9"] = actions.get("agent_0")
    plain = env._plain_actions(actions)
    batched = _checked_by_the_batch(env, actions)
    event("plain" if plain is not None else "batched")
    if plain is None:
        return  # the batched checker decides: accepted or refused, as for any other form
    assert not isinstance(batched, Exception), f"the plain check accepted what the checker refuses: {batched}"
    for mine, theirs in zip(plain, batched, strict=True):
        if theirs is None:
            assert mine is None
        else:
            assert mine.dtype == theirs.dtype and mine.shape == theirs.shape
            assert mine.tobytes() == theirs.tobytes()


@pytest.mark.parametrize("with_message", [True, False])
def test_the_common_form_takes_the_plain_check(tiny_world, with_message) -> None:
    """Samplers' and policies' actions (Python ints, a float32 message) skip the batched checker,
    a finished agent left out or given None included; other forms and configs do not."""
    options = {} if with_message else {"message_source": "observation"}
    env = CoopVLNParallelEnv(tiny_world, split="train", msg_dim=MSG_DIM, **options)
    env.reset(seed=0)

    def act(move=0):
        out = {"move": move, "send": 1}
        if with_message:
            out["message"] = np.ones(MSG_DIM, np.float32)
        return out

    assert env._plain_actions({a: act() for a in env.agents}) is not None
    env.agents = ["agent_1"]
    assert env._plain_actions({"agent_1": act()}) is not None
    assert env._plain_actions({"agent_0": None, "agent_1": act()}) is not None
    assert env._plain_actions({"agent_0": act(), "agent_1": act()}) is not None  # checked, then idle
    assert env._plain_actions({"agent_1": {**act(), "move": np.int64(0)}}) is None
    assert env._plain_actions({}) is None  # the live agent's action is missing
    tokens = CoopVLNParallelEnv(tiny_world, split="train", message_source="token", message_tokens=2)
    tokens.reset(seed=0)
    ids = np.zeros(2, np.int64)
    assert tokens._plain_actions({a: {"move": 0, "send": 1, "message": ids} for a in tokens.agents}) is None


def test_observations_over_a_memory_mapped_table_are_plain_read_only_arrays(tiny_world, tmp_path) -> None:
    """Rows of a memory-mapped feature table reach the caller as plain read-only ndarrays (not
    np.memmap rows), equal to the rows of the same world loaded into memory."""
    from coopvln_env.features.npy import write_npy_features
    from coopvln_env.worlds import load_world
    from tests.helpers import tiny_procedural_config

    path = write_npy_features(tiny_world.features, tmp_path / "feats.npy")
    mapped = load_world(procedural_config=tiny_procedural_config(), features=path)
    envs = [CoopVLNParallelEnv(w, split="train", msg_dim=MSG_DIM) for w in (tiny_world, mapped)]
    traces = []
    for env in envs:
        env.reset(seed=4)
        rng, trace = np.random.default_rng(4), []
        message = np.ones(MSG_DIM, np.float32)
        while env.agents:
            moves = rng.integers(0, env.core.STOP + 1, len(env.possible_agents)).tolist()
            obs, *_ = env.step(
                {a: {"move": moves[i], "send": 1, "message": message} for i, a in enumerate(env.agents)}
            )
            for o in obs.values():
                for k, v in o.items():
                    assert type(v) is np.ndarray, f"{k}: {type(v).__name__}"
            trace.append({a: {k: v.tobytes() for k, v in o.items()} for a, o in obs.items()})
        traces.append(trace)
    assert traces[0] == traces[1]
