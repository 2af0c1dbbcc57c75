"""The device-resident core (coopvln_env.core.torch_core) equals the numpy core, step for step, on the CPU.

Both cores are driven with the same random actions (legal moves, random send bits, random
message payloads) and compared after every reset and step: every observation key in both
observation modes, rewards, terminations, truncations, every info, and the oracle. Then the
errors (the same message for the same bad action), the options it refuses, the trainer (the
same metrics and weights with either backend, and a run resumed on the other backend ends
where an uninterrupted one does), and that ``import coopvln_env`` stays torch-free.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from coopvln_env.core import EnvConfig, RewardConfig, VectorCoopVLN
from coopvln_env.core.torch_core import TorchVectorCoopVLN
from coopvln_env.errors import ActionError, ConfigError


def _split(world) -> str:
    return "val_unseen" if "val_unseen" in world.splits else "train"


def assert_same(np_value, torch_value, what) -> None:
    """Equal values, shapes and dtypes (a dict compares key by key)."""
    if isinstance(np_value, dict):
        assert np_value.keys() == torch_value.keys(), what
        for key in np_value:
            assert_same(np_value[key], torch_value[key], f"{what}[{key!r}]")
        return
    assert isinstance(torch_value, torch.Tensor), what
    got = torch_value.cpu().numpy()
    want = np.asarray(np_value)
    assert got.dtype == want.dtype, (what, got.dtype, want.dtype)
    assert got.shape == want.shape, (what, got.shape, want.shape)
    assert np.array_equal(got, want), what


def random_actions(rng, obs, core, send_rate: float, as_tensor: bool) -> dict:
    """Legal moves (any allowed candidate or STOP), random send bits and random message payloads;
    with ``addressing="direct"`` random recipient masks (drawn last, so other draws are unchanged)."""
    mask = np.asarray(obs["move_mask"]).astype(bool)
    scores = rng.random(mask.shape) * mask
    move = scores.argmax(axis=-1)
    send = (rng.random(move.shape) < send_rate).astype(np.int64)
    actions = {"move": move, "send": send}
    if core.config.message_source == "action":
        actions["message"] = rng.standard_normal((*move.shape, core.msg_dim)).astype(np.float32)
    if "to" in core.action_checker.fields:
        actions["to"] = (rng.random((*move.shape, core.num_agents)) < 0.5).astype(np.int8)
    if as_tensor:
        return {k: torch.as_tensor(v) for k, v in actions.items()}
    return actions


def run_pair(world, config: EnvConfig, num_envs: int = 6, steps: int = 30, seed: int = 0, send_rate=0.5):
    """Step both cores with the same actions and compare everything after every call."""
    ref = VectorCoopVLN(world, num_envs=num_envs, config=config, seed=seed)
    dev = TorchVectorCoopVLN(world, num_envs=num_envs, config=config, seed=seed, device="cpu")
    rng = np.random.default_rng(seed)
    obs_n, info_n = ref.reset(seed=seed + 1)
    obs_t, info_t = dev.reset(seed=seed + 1)
    assert_same(obs_n, obs_t, "reset obs")
    assert_same(info_n, info_t, "reset infos")
    for t in range(steps):
        assert_same(ref.oracle.teacher_moves(), dev.oracle.teacher_moves(), f"teacher at {t}")
        assert_same(ref.oracle.distance_to_goal(), dev.oracle.distance_to_goal(), f"distance at {t}")
        actions = random_actions(rng, obs_n, ref, send_rate, as_tensor=False)
        out_n = ref.step(actions)
        # Tensors (the device path), and every third step host arrays (the numpy checker's path).
        out_t = dev.step(actions if t % 3 == 2 else {k: torch.as_tensor(v) for k, v in actions.items()})
        for name, a, b in zip(("obs", "rewards", "terminated", "truncated", "infos"), out_n, out_t):
            assert_same(a, b, f"{name} at step {t}")
        obs_n = out_n[0]
        if not config.autoreset and not out_n[4]["active"].any():
            obs_n, _ = ref.reset()
            assert_same(obs_n, dev.reset()[0], f"reset obs after step {t}")
    return ref, dev


# ----------------------------------------------------------------------------- step for step
VARIANTS = [
    dict(),
    dict(obs_mode="indices"),
    dict(budget=None, finished_can_send=True),
    dict(budget=0),
    dict(budget=1, instruction_access="leader"),
    dict(budget=2, instruction_access="split", num_agents=3),
    dict(budget=None, instruction_access="none"),
    dict(obs_mode="indices", include_panorama=True, angle_feat_size=8, partner_heading="uniform"),
    dict(include_panorama=True, feature_dtype="float16", message_source="observation"),
    dict(num_agents=4, budget=None, episode_order="sequential", autoreset=False),
    dict(num_agents=1, rewards=RewardConfig(progress=0.5, success=1.25, failure=0.0, message_cost=0.1)),
    dict(talk_rounds=1, instruction_access="leader"),
    dict(talk_rounds=3, budget=None, finished_can_send=True, obs_mode="indices", max_steps=6),
    dict(talk_rounds=2, budget=2, rewards=RewardConfig(message_cost=0.5), autoreset=False),
    dict(addressing="direct", num_agents=3, budget=2),
    dict(addressing="direct", num_agents=2, budget=None),
    dict(addressing="direct", num_agents=4, talk_rounds=1, message_source="observation"),
]


@pytest.mark.parametrize(
    "options", VARIANTS, ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()) or "default"
)
def test_equal_to_numpy_on_the_default_world(default_procedural_world, options) -> None:
    world = default_procedural_world
    run_pair(world, EnvConfig(split=_split(world), **options), num_envs=6, steps=30)


@pytest.mark.parametrize("options", [dict(), dict(obs_mode="indices", budget=1, finished_can_send=True)])
def test_equal_to_numpy_on_small_worlds(corridor_world, tiny_world, options) -> None:
    for world in (corridor_world, tiny_world):
        run_pair(world, EnvConfig(split=_split(world), max_steps=8, **options), num_envs=5, steps=25)


@pytest.mark.parametrize("options", [dict(), dict(obs_mode="indices", budget=1, num_agents=3)])
def test_equal_to_numpy_on_real_graphs(real_world, options) -> None:
    run_pair(real_world, EnvConfig(split="val_unseen", **options), num_envs=8, steps=25)


def test_equal_to_numpy_for_any_options(tiny_world) -> None:
    @settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(
        num_agents=st.integers(1, 5),
        budget=st.one_of(st.none(), st.integers(0, 4)),
        obs_mode=st.sampled_from(["features", "indices"]),
        access=st.sampled_from(["all", "leader", "split", "none"]),
        finished_can_send=st.booleans(),
        autoreset=st.booleans(),
        max_steps=st.integers(1, 12),
        msg_dim=st.sampled_from([4, 8, 16, 64]),
        send_rate=st.floats(0.0, 1.0),
        seed=st.integers(0, 2**16),
    )
    def check(
        num_agents,
        budget,
        obs_mode,
        access,
        finished_can_send,
        autoreset,
        max_steps,
        msg_dim,
        send_rate,
        seed,
    ):
        config = EnvConfig(
            split="train",
            num_agents=num_agents,
            budget=budget,
            obs_mode=obs_mode,
            instruction_access=access,
            finished_can_send=finished_can_send,
            autoreset=autoreset,
            max_steps=max_steps,
            msg_dim=msg_dim,
        )
        run_pair(tiny_world, config, num_envs=4, steps=20, seed=seed, send_rate=send_rate)

    check()


def test_equal_to_numpy_with_talk_rounds_and_addressing(tiny_world) -> None:
    @settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(
        num_agents=st.integers(1, 5),
        budget=st.one_of(st.none(), st.integers(0, 4)),
        talk_rounds=st.integers(0, 3),
        addressing=st.sampled_from(["broadcast", "direct"]),
        finished_can_send=st.booleans(),
        autoreset=st.booleans(),
        max_steps=st.integers(1, 8),
        send_rate=st.floats(0.0, 1.0),
        seed=st.integers(0, 2**16),
    )
    def check(
        num_agents, budget, talk_rounds, addressing, finished_can_send, autoreset, max_steps, send_rate, seed
    ):
        config = EnvConfig(
            split="train",
            num_agents=num_agents,
            budget=budget,
            talk_rounds=talk_rounds,
            addressing=addressing,
            finished_can_send=finished_can_send,
            autoreset=autoreset,
            max_steps=max_steps,
            msg_dim=8,
        )
        run_pair(tiny_world, config, num_envs=4, steps=20, seed=seed, send_rate=send_rate)

    check()


def test_same_episodes_for_the_same_seed_and_explicit_indices(tiny_world) -> None:
    cfg = EnvConfig(split="train", msg_dim=8)
    ref = VectorCoopVLN(tiny_world, num_envs=7, config=cfg, seed=11)
    dev = TorchVectorCoopVLN(tiny_world, num_envs=7, config=cfg, seed=11)
    for _ in range(3):  # the constructor's seed, then the generator carried on
        assert_same(ref.reset()[1]["episode_index"], dev.reset()[1]["episode_index"], "drawn episodes")
    idx = np.array([3, 1, 4, 1, 5, 9, 2])
    want = ref.reset(options={"episode_indices": idx})[1]["episode_index"]
    for given_idx in (idx, torch.as_tensor(idx)):
        assert_same(want, dev.reset(options={"episode_indices": given_idx})[1]["episode_index"], "explicit")
    assert dev.episode(2) == ref.episode(2)


def test_tensors_stay_valid_after_later_steps(tiny_world) -> None:
    """The core never writes a tensor it handed out (unlike the numpy core's reused buffers)."""
    core = TorchVectorCoopVLN(tiny_world, num_envs=3, config=EnvConfig(split="train", msg_dim=8), seed=0)
    obs, infos = core.reset(seed=0)
    kept = {k: v.clone() for k, v in {**obs, **infos}.items()}
    rng = np.random.default_rng(0)
    for _ in range(5):
        core.step(random_actions(rng, obs, core, 1.0, as_tensor=True))
    for k, v in {**obs, **infos}.items():
        assert torch.equal(v, kept[k]), k


def test_infos_of_both_cores_follow_info_fields(tiny_world) -> None:
    from coopvln_env.core.vector_env import INFO_FIELDS

    cfg = EnvConfig(split="train", msg_dim=8)
    shapes = {"agent": (3, cfg.num_agents), "env": (3,)}
    ref = VectorCoopVLN(tiny_world, num_envs=3, config=cfg, seed=0)
    dev = TorchVectorCoopVLN(tiny_world, num_envs=3, config=cfg, seed=0)
    infos = [ref.reset(seed=0)[1], dev.reset(seed=0)[1]]
    actions = {"move": np.zeros((3, 2), np.int64), "send": np.ones((3, 2), np.int64)}
    actions["message"] = np.zeros((3, 2, 8), np.float32)
    infos += [ref.step(actions)[4], dev.step(actions)[4]]
    for info in infos:
        assert list(info) == [f.name for f in INFO_FIELDS]
        for f in INFO_FIELDS:
            value = info[f.name]
            got = str(value.dtype).removeprefix("torch.")
            assert (got, tuple(value.shape)) == (f.dtype, shapes[f.per]), f.name


def test_the_device_cores_infos_are_copies_of_its_state(tiny_world) -> None:
    """Writing an info of the torch core changes nothing (the numpy core's are read-only)."""
    cfg = EnvConfig(split="train", msg_dim=8, autoreset=False)
    ref = VectorCoopVLN(tiny_world, num_envs=4, config=cfg, seed=0)
    dev = TorchVectorCoopVLN(tiny_world, num_envs=4, config=cfg, seed=0)
    obs_n, info_n = ref.reset(seed=1)
    _, info_t = dev.reset(seed=1)
    assert not any(v.flags.writeable for v in info_n.values())
    rng = np.random.default_rng(0)
    for t in range(6):
        for value in info_t.values():
            value.logical_not_() if value.dtype == torch.bool else value.add_(1)
        actions = random_actions(rng, obs_n, ref, 0.5, as_tensor=False)
        out_n, out_t = ref.step(actions), dev.step(actions)
        for name, a, b in zip(("obs", "rewards", "terminated", "truncated", "infos"), out_n, out_t):
            assert_same(a, b, f"{name} at step {t}")
        obs_n, info_t = out_n[0], out_t[4]


# ----------------------------------------------------------------------------- errors
def _bad_actions(core: VectorCoopVLN) -> list[dict]:
    e, n, m, k = core.num_envs, core.num_agents, core.msg_dim, core.max_candidates
    ok = {
        "move": np.zeros((e, n), np.int64),
        "send": np.zeros((e, n), np.int64),
        "message": np.zeros((e, n, m), np.float32),
    }
    nan = ok["message"].copy()
    nan[1, 0, 3] = np.nan
    huge = ok["message"].astype(np.float64)
    huge[0, 1, 0] = 1e300  # finite in float64, inf as the float32 payload
    outside = ok["move"].copy()
    outside[1, 1] = k + 1
    negative = ok["send"].copy()
    negative[0, 1] = -1
    fractional = ok["move"].astype(np.float64)
    fractional[1, 0] = 0.5
    return [
        {**ok, "move": outside},
        {**ok, "send": negative},
        {**ok, "send": ok["send"] + 2},
        {**ok, "move": fractional},
        {**ok, "move": ok["move"].astype(np.float32)},  # whole floats are accepted
        {**ok, "message": nan},
        {**ok, "message": huge},
        {**ok, "message": ok["message"].astype(bool)},
        {**ok, "message": ok["message"][:, :, :-1]},
        {**ok, "move": ok["move"][:, :1]},
        {"move": ok["move"], "send": ok["send"]},
        {**ok, "extra": 1},
    ]


def _outcome(core, actions):
    try:
        core.step(actions)
    except ActionError as exc:
        return type(exc), str(exc)
    return None


@pytest.mark.filterwarnings("ignore:overflow encountered in cast:RuntimeWarning")  # 1e300 as float32
def test_bad_actions_give_the_numpy_core_error(tiny_world) -> None:
    cfg = EnvConfig(split="train", msg_dim=8)
    ref = VectorCoopVLN(tiny_world, num_envs=2, config=cfg, seed=0)
    dev = TorchVectorCoopVLN(tiny_world, num_envs=2, config=cfg, seed=0)
    ref.reset(seed=0)
    dev.reset(seed=0)
    errors = 0
    for actions in _bad_actions(ref):
        want = _outcome(ref, actions)
        errors += want is not None
        as_tensors = {k: torch.as_tensor(v) for k, v in actions.items()}
        assert _outcome(dev, as_tensors) == want, (want, actions.keys())
        assert _outcome(dev, actions) == want  # numpy input goes through the same checker
    assert errors == len(_bad_actions(ref)) - 1
    assert _outcome(dev, "move") == _outcome(ref, "move")


@pytest.mark.filterwarnings("ignore:overflow encountered in cast:RuntimeWarning")
def test_bad_recipient_masks_give_the_numpy_core_error(tiny_world) -> None:
    cfg = EnvConfig(split="train", msg_dim=8, num_agents=3, addressing="direct")
    ref = VectorCoopVLN(tiny_world, num_envs=2, config=cfg, seed=0)
    dev = TorchVectorCoopVLN(tiny_world, num_envs=2, config=cfg, seed=0)
    ref.reset(seed=0)
    dev.reset(seed=0)
    ok = {
        "move": np.zeros((2, 3), np.int64),
        "send": np.ones((2, 3), np.int64),
        "message": np.zeros((2, 3, 8), np.float32),
        "to": np.ones((2, 3, 3), np.int8),
    }
    two = ok["to"].copy()
    two[1, 2, 0] = 2
    half = ok["to"].astype(np.float64)
    half[0, 1, 1] = 0.5
    cases = [{**ok, "to": two}, {**ok, "to": half}, {**ok, "to": ok["to"][:, :, :2]}, {**ok, "to": -ok["to"]}]
    cases += [{**ok, "to": ok["to"].astype(bool)}, {**ok, "to": ok["to"].astype(np.float32)}]  # both legal
    outcomes = []
    for actions in cases:
        want = _outcome(ref, actions)
        outcomes.append(want)
        assert _outcome(dev, {k: torch.as_tensor(v) for k, v in actions.items()}) == want
        assert _outcome(dev, actions) == want
    assert outcomes[0][1] == "agent_2 (env 1): action field 'to' is outside [0, 1]"
    assert "agent_1 (env 0): action field 'to' must be an integer" in outcomes[1][1]
    assert outcomes[-2:] == [None, None]


def test_a_move_in_a_talk_round_raises_the_same_error_under_illegal_move_raise(tiny_world) -> None:
    cfg = EnvConfig(split="train", msg_dim=8, talk_rounds=1, illegal_move="raise")
    ref = VectorCoopVLN(tiny_world, num_envs=2, config=cfg, seed=0)
    dev = TorchVectorCoopVLN(tiny_world, num_envs=2, config=cfg, seed=0)
    ref.reset(seed=0)
    dev.reset(seed=0)
    move = np.full((2, 2), ref.STOP)
    move[1, 0] = 0
    actions = {"move": move, "send": np.zeros((2, 2), np.int64), "message": np.zeros((2, 2, 8), np.float32)}
    want = _outcome(ref, actions)
    assert want is not None and want[1].startswith("agent_0 (env 1): action field 'move' must be")
    assert _outcome(dev, {k: torch.as_tensor(v) for k, v in actions.items()}) == want


def test_a_masked_move_raises_the_same_error_under_illegal_move_raise(corridor_world) -> None:
    cfg = EnvConfig(split="train", illegal_move="raise")
    ref = VectorCoopVLN(corridor_world, num_envs=2, config=cfg, seed=0)
    dev = TorchVectorCoopVLN(corridor_world, num_envs=2, config=cfg, seed=0)
    obs, _ = ref.reset(seed=0)
    dev.reset(seed=0)
    mask = np.asarray(obs["move_mask"])
    move = np.full((2, 2), ref.STOP)
    move[1, 1] = int(np.flatnonzero(mask[1, 1, :-1] == 0)[0])  # a padded candidate slot
    actions = {
        "move": move,
        "send": np.zeros((2, 2), np.int64),
        "message": np.zeros((2, 2, ref.msg_dim), np.float32),
    }
    want = _outcome(ref, actions)
    assert want is not None and "agent_1 (env 1)" in want[1]
    assert _outcome(dev, {k: torch.as_tensor(v) for k, v in actions.items()}) == want


def test_an_option_it_does_not_implement_is_refused_by_name(tiny_world, monkeypatch) -> None:
    import coopvln_env.core.torch_core as torch_core

    monkeypatch.setattr(torch_core, "SUPPORTED_OPTIONS", torch_core.SUPPORTED_OPTIONS - {"finished_can_send"})
    cfg = EnvConfig(split="train", finished_can_send=True)
    with pytest.raises(ConfigError, match=r"finished_can_send=True.*VectorCoopVLN"):
        TorchVectorCoopVLN(tiny_world, num_envs=2, config=cfg)
    TorchVectorCoopVLN(tiny_world, num_envs=2, config=EnvConfig(split="train"))  # the default is fine


def test_import_coopvln_env_stays_torch_free() -> None:
    code = (
        "import sys, coopvln_env, coopvln_env.core, coopvln_env.core.xp, coopvln_env.oracle, "
        "coopvln_env.bench.env_bench, coopvln_env.bench.memory_probe, coopvln_env.coopvln_v0; "
        "assert 'torch' not in sys.modules, 'torch imported'; "
        "assert 'coopvln_env.core.torch_core' not in sys.modules"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


# ----------------------------------------------------------------------------- the trainer
def _train_outcome(world, run_dir, config, phases=(1, 2, 3)):
    from agents.training import train
    from agents.training.checkpoint import load_checkpoint, read_metrics
    from tests.test_interruption import strip_timings

    train(world, config, run_dir, phases=phases, progress=False)
    ckpt = load_checkpoint(run_dir / "checkpoints" / "phase3.pt")
    return ckpt, strip_timings(read_metrics(run_dir / "metrics.jsonl"))


def _assert_same_run(a, b) -> None:
    (ckpt_a, metrics_a), (ckpt_b, metrics_b) = a, b
    assert metrics_a == metrics_b
    for part in ("backbone", "gate_mlp", "talk_head"):
        for key, value in (ckpt_a[part] or {}).items():
            assert torch.equal(value, ckpt_b[part][key]), (part, key)


@pytest.mark.parametrize(
    "variant",
    [
        dict(),
        dict(gate_kind="reinforce", message_grad=True, phase1_messages="random", instruction_access="leader"),
    ],
    ids=["paper", "reinforce-message-grad-leader"],
)
def test_training_is_the_same_with_either_backend(tiny_world, tmp_path, variant) -> None:
    from agents.training.run import make_core
    from tests.helpers import tiny_train_config

    runs = {}
    for backend in ("numpy", "torch"):
        config = tiny_train_config(env_backend=backend, **variant)
        core = make_core(tiny_world, config, "train", 3)
        assert isinstance(core, TorchVectorCoopVLN) == (backend == "torch")
        runs[backend] = _train_outcome(tiny_world, tmp_path / backend, config)
    _assert_same_run(runs["numpy"], runs["torch"])


def test_auto_backend_is_torch_on_cuda_only() -> None:
    from agents.training.run import env_backend
    from tests.helpers import tiny_train_config

    assert env_backend(tiny_train_config()) == "numpy"
    assert env_backend(tiny_train_config(device="cuda")) == "torch"
    assert env_backend(tiny_train_config(device="cuda", env_backend="numpy")) == "numpy"
    with pytest.raises(ConfigError, match="env_backend"):
        tiny_train_config(env_backend="jax")


def test_a_run_resumed_on_the_other_backend_ends_as_an_uninterrupted_one(
    tiny_world, tmp_path, monkeypatch
) -> None:
    """Killed in phase 1 after its partial checkpoint with the torch core, resumed with numpy."""
    import agents.training.imitation as imitation
    from tests.helpers import tiny_train_config

    config = tiny_train_config(phase1_updates=6, checkpoint_every=2)
    reference = _train_outcome(tiny_world, tmp_path / "reference", config.replace(env_backend="numpy"))

    real_batch, calls = imitation.imitation_batch, {"n": 0}

    def dies_at_the_fourth(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 4:
            raise SystemExit("killed")  # the partial checkpoint of update 2 is on disk
        return real_batch(*args, **kwargs)

    monkeypatch.setattr(imitation, "imitation_batch", dies_at_the_fourth)
    run_dir = tmp_path / "resumed"
    with pytest.raises(SystemExit):
        _train_outcome(tiny_world, run_dir, config.replace(env_backend="torch"))
    assert (run_dir / "checkpoints" / "phase1.partial.pt").exists()
    monkeypatch.setattr(imitation, "imitation_batch", real_batch)
    _assert_same_run(reference, _train_outcome(tiny_world, run_dir, config.replace(env_backend="numpy")))


def test_deliver_messages_takes_the_device_cores_infos() -> None:
    from agents.training.rollout import deliver_messages

    context = torch.arange(12, dtype=torch.float32).reshape(6, 2)
    sent = np.array([[True, False], [True, True], [False, False]])
    assert torch.equal(deliver_messages(context, sent), deliver_messages(context, torch.as_tensor(sent)))


# ----------------------------------------------------------------------------- the bench row
def test_bench_device_rows_beside_the_numpy_core(corridor_world) -> None:
    from coopvln_env.bench.env_bench import device_core_rows, format_rows

    rows = device_core_rows(corridor_world, "line", "cpu", batch=8, seconds=0.05)
    assert [(r["impl"], r["device"], r["batch"], r["mode"]) for r in rows] == [
        ("vector_core", "cpu", 8, "indices"),
        ("torch_core", "cpu", 8, "indices"),
    ]
    assert all(r["agent_steps_per_s"] > 0 and r["timing"] == "wall" for r in rows)
    assert rows[0]["vs_numpy"] == 1.0
    text = format_rows(rows)
    assert "torch_core[cpu]" in text and "the numpy core" in text


def test_bench_cli_wants_a_device_for_the_device_flags(capsys) -> None:
    from agents.cli import main

    assert main(["bench", "env", "--batch", "64"]) == 2
    assert "--device" in capsys.readouterr().err
