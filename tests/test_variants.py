"""The communication variants (docs/variants.md): who observes the instruction, who may send,
the sender-side hindsight label, and messages that carry gradient."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test
from pettingzoo.utils.conversions import parallel_to_aec

from coopvln_env.core import EnvConfig, VectorCoopVLN
from coopvln_env.core.instructions import split_text
from coopvln_env.errors import ConfigError
from coopvln_env.pettingzoo_env import CoopVLNParallelEnv

VARIANTS = [
    {"instruction_access": "leader"},
    {"instruction_access": "split"},
    {"instruction_access": "none"},
    {"finished_can_send": True, "absorbing": True},
    {"instruction_access": "leader", "finished_can_send": True, "budget": None},
]


@pytest.fixture(scope="module")
def unseen_world():
    """A procedural world on a seed no other test uses (the variants must not rely on one world)."""
    from coopvln_env.worlds import load_world
    from tests.helpers import tiny_procedural_config

    return load_world(procedural_config=dataclasses.replace(tiny_procedural_config(), seed=9117))


def _instruction_words(world, split: str) -> set[int]:
    """Every token id of the split's instructions but the specials (ids 0-3)."""
    tokens, _ = world.vocab.encode_batch([ep.instruction for ep in world.episodes(split)], max_len=80)
    return set(np.unique(tokens).tolist()) - {0, 1, 2, 3}


@pytest.mark.parametrize("options", VARIANTS, ids=lambda o: "-".join(f"{k}={v}" for k, v in o.items()))
def test_pettingzoo_api_per_variant(unseen_world, options):
    def make():
        return CoopVLNParallelEnv(unseen_world, split="val_unseen", **options)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        parallel_api_test(make(), num_cycles=100)
        api_test(parallel_to_aec(make()), num_cycles=30)


def test_unknown_instruction_access_is_a_config_error():
    with pytest.raises(ConfigError, match="instruction_access"):
        EnvConfig(instruction_access="nobody")


def _rollout_obs(core: VectorCoopVLN, seed: int, steps: int = 30):
    """Observations of a random rollout that sends at every step (autoreset on: many episodes)."""
    rng = np.random.default_rng(seed)
    obs, _ = core.reset(seed=seed)
    yield obs
    for _ in range(steps):
        legal = obs["move_mask"].astype(bool)
        move = np.array([[rng.choice(np.flatnonzero(m)) for m in row] for row in legal])
        acts = {"move": move, "send": np.ones_like(move)}
        acts["message"] = rng.normal(size=(core.num_envs, core.num_agents, core.msg_dim)).astype(np.float32)
        obs, *_ = core.step(acts)
        yield obs


@pytest.mark.parametrize("obs_mode", ["indices", "features"])
@pytest.mark.parametrize("access, first_guided", [("leader", 1), ("none", 0)])
def test_guided_agents_observe_no_instruction_token(unseen_world, obs_mode, access, first_guided):
    """Guided agents (all but agent_0 under "leader", every agent under "none") get all-<PAD>
    and a zero mask; every other key is what "all" gives them, so the variant opens no other
    route to the instruction (the env's other keys hold views, masks and counters, and messages
    come only from partners' actions)."""
    words = _instruction_words(unseen_world, "val_unseen")
    kw = dict(split="val_unseen", num_agents=3, obs_mode=obs_mode, include_panorama=True)
    variant = VectorCoopVLN(unseen_world, 4, EnvConfig(instruction_access=access, **kw), seed=1)
    paper = VectorCoopVLN(unseen_world, 4, EnvConfig(**kw), seed=1)
    heard = 0
    for obs, ref in zip(_rollout_obs(variant, 1), _rollout_obs(paper, 1)):
        for key, value in obs.items():
            guided = np.asarray(value)[:, first_guided:]
            if key in ("instruction", "instruction_mask"):
                assert not np.any(guided), key
                assert not np.isin(guided, list(words)).any()
            else:
                np.testing.assert_array_equal(guided, np.asarray(ref[key])[:, first_guided:], err_msg=key)
        np.testing.assert_array_equal(
            obs["instruction"][:, :first_guided], ref["instruction"][:, :first_guided]
        )
        heard += int(np.isin(obs["instruction"][:, 0], list(words)).any())
    assert heard == (0 if access == "none" else 31)  # the leader hears it at every step


def test_all_is_the_default_and_unchanged(unseen_world):
    base = VectorCoopVLN(unseen_world, num_envs=3, config=EnvConfig(split="val_unseen"), seed=4)
    same = VectorCoopVLN(
        unseen_world, num_envs=3, config=EnvConfig(split="val_unseen", instruction_access="all"), seed=4
    )
    for a, b in zip(_rollout_obs(base, 4, 10), _rollout_obs(same, 4, 10)):
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
    assert not np.array_equal(a["instruction"][:, 0], np.zeros_like(a["instruction"][:, 0]))


def test_split_gives_each_agent_only_its_share(unseen_world):
    cfg = EnvConfig(split="val_unseen", instruction_access="split")
    core = VectorCoopVLN(unseen_world, num_envs=2, config=cfg, seed=2)
    obs, info = core.reset(seed=2)
    vocab = unseen_world.vocab
    for e in range(2):
        ep = core.episodes[int(info["episode_index"][e])]
        parts = split_text(ep.instruction, 2)
        assert " ".join(parts).split() == ep.instruction.split()  # nothing lost, nothing repeated
        for k in range(2):
            want, _ = vocab.encode_batch([parts[k]], max_len=cfg.instruction_len)
            np.testing.assert_array_equal(obs["instruction"][e, k], want[0])
        assert not np.array_equal(obs["instruction"][e, 0], obs["instruction"][e, 1])


def test_split_text_rule():
    # Sentence s of S goes to agent floor(s * N / S): the last agent always gets the last one.
    three = "Go left. Pass the sofa. Stop at the door."
    assert split_text(three, 2) == ["Go left. Pass the sofa.", "Stop at the door."]
    assert split_text("A. B. C. D.", 3) == ["A. B.", "C.", "D."]
    assert split_text("Walk ahead and stop.", 2) == ["Walk ahead", "and stop."]  # one sentence: words


def _finished_send_run(world, finished_can_send: bool):
    """Agent 1 stops at once, agent 0 walks and stays silent; agent 1 asks to send every step."""
    cfg = EnvConfig(split="val_unseen", budget=2, finished_can_send=finished_can_send, autoreset=False)
    core = VectorCoopVLN(world, num_envs=1, config=cfg, seed=0)
    obs, _ = core.reset(options={"episode_indices": [0]})
    sent, masks = [], []
    for t in range(4):
        move0 = int(np.flatnonzero(obs["move_mask"][0, 0, :-1])[0])
        acts = {
            "move": np.array([[move0, core.STOP]]),
            "send": np.array([[0, 1]]),
            "message": np.full((1, 2, core.msg_dim), t + 1.0, dtype=np.float32),
        }
        masks.append(obs["send_mask"][0, 1, 1])
        obs, _, _, _, info = core.step(acts)
        sent.append(bool(info["transmitted"][0, 1]))
        if not info["active"][0].any():
            break
    return sent, masks, obs


def test_finished_can_send_keeps_a_stopped_agent_talking_within_budget(unseen_world):
    sent, masks, _ = _finished_send_run(unseen_world, True)
    assert sent[:3] == [True, True, False]  # budget 2, then blocked
    assert masks[:3] == [1, 1, 0]
    sent, masks, _ = _finished_send_run(unseen_world, False)
    assert sent[:3] == [True, False, False]  # the paper: a stopped agent is silent
    assert masks[:3] == [1, 0, 0]


# ------------------------------------------------------------------ hindsight labels
# A hand-built rollout: T = 3 steps, E = 1, N = 2. Agent 0 is right at steps 0 and 2 and wrong
# at step 1; agent 1 is wrong at step 0, right at step 1 and finished at step 2.
PRED = np.array([[[1, 5]], [[4, 2]], [[3, 0]]])
TEACH = np.array([[[1, 2]], [[0, 2]], [[3, 0]]])
ACTIVE = np.array([[[True, True]], [[True, True]], [[True, False]]])


def test_paper_label_rule_on_a_hand_built_rollout():
    from agents.training.labels import hindsight_labels

    y, valid = hindsight_labels(PRED, TEACH, ACTIVE, "exclude", "paper")
    # y_i(t) = i wrong and partner right: agent 1 at t=0, agent 0 at t=1; t=2 has no active partner.
    np.testing.assert_array_equal(y[:, 0], [[0, 1], [1, 0], [0, 0]])
    np.testing.assert_array_equal(valid[:, 0], [[True, True], [True, True], [False, False]])


def test_sender_label_rule_on_a_hand_built_rollout():
    from agents.training.labels import hindsight_labels

    y, valid = hindsight_labels(PRED, TEACH, ACTIVE, "exclude", "sender")
    # y_j(t) = j right at t and a partner wrong at t+1. The only "partner wrong at t+1" is
    # agent 0 at t=1, whose sender would be agent 1 at t=0, and agent 1 is wrong then: no label.
    np.testing.assert_array_equal(y[:, 0], [[0, 0], [0, 0], [0, 0]])
    # Valid: j active at t and a partner active at t+1: t=0 both; t=1 agent 1 (agent 0 active at 2).
    np.testing.assert_array_equal(valid[:, 0], [[True, True], [False, True], [False, False]])
    # Make agent 1 right at t=0: it should now send, since agent 0 will be wrong at t=1.
    pred = PRED.copy()
    pred[0, 0, 1] = 2
    y, _ = hindsight_labels(pred, TEACH, ACTIVE, "exclude", "sender")
    np.testing.assert_array_equal(y[:, 0], [[0, 1], [0, 0], [0, 0]])
    # The paper's rule labels the receiver instead (agent 0 at t=1), not the sender.
    y_paper, _ = hindsight_labels(pred, TEACH, ACTIVE, "exclude", "paper")
    np.testing.assert_array_equal(y_paper[:, 0], [[0, 0], [1, 0], [0, 0]])


def test_sender_rule_zero_keeps_steps_without_a_next_partner():
    from agents.training.labels import hindsight_labels

    _, valid = hindsight_labels(PRED, TEACH, ACTIVE, "zero", "sender")
    np.testing.assert_array_equal(valid[:, 0], ACTIVE[:, 0])
    with pytest.raises(ConfigError, match="label rule"):
        hindsight_labels(PRED, TEACH, ACTIVE, "exclude", "receiver")


# ------------------------------------------------------------------ messages in torch
def _rollout_parts(
    world,
    *,
    message_grad: bool,
    num_agents: int = 2,
    budget: int | None = 3,
    message_head: bool = False,
    message_tokens: int = 0,
    message_memory: bool = False,
):
    import torch

    from agents.agent import CoopAgent
    from agents.gating import AlwaysGate
    from agents.training import TrainConfig
    from agents.training.rollout import BatchRollout, teacher_moves
    from agents.training.run import build_backbone, feature_rows, make_core, resolve_model_config

    cfg = TrainConfig.quick(
        num_envs=4, num_agents=num_agents, instruction_access="leader", message_grad=message_grad
    )
    model = cfg.model.replace(message_head=message_head)
    if message_tokens:
        model = model.replace(message_tokens=message_tokens, msg_dim=message_tokens * model.text_dim)
    cfg = cfg.replace(model=model.replace(message_memory=message_memory))
    torch.manual_seed(0)
    backbone = build_backbone(resolve_model_config(world, cfg), world)
    backbone.eval()  # no dropout: the two paths see the same numbers
    core = make_core(world, cfg, "train", budget)
    agent = CoopAgent(backbone, AlwaysGate(), feature_table=feature_rows(world))
    episodes = BatchRollout(core, agent, np.arange(4), teacher_moves, message_grad=message_grad)
    return backbone, core, episodes


@pytest.mark.parametrize("num_agents", [2, 3])
def test_torch_messages_are_the_env_deliveries_step_for_step(tiny_world, num_agents):
    backbone, core, episodes = _rollout_parts(tiny_world, message_grad=True, num_agents=num_agents)
    e, n = core.num_envs, core.num_agents
    delivered = 0
    for step in episodes:
        env_msg = np.asarray(episodes.obs["message"]).reshape(e * n, -1)
        torch_msg = step.result.inputs.message.detach().numpy()
        arrived = np.asarray(episodes.obs["message_from"]).reshape(e * n, -1).any(axis=1)
        np.testing.assert_array_equal(step.result.inputs.message_arrived.numpy(), arrived)
        if n == 2:
            np.testing.assert_array_equal(torch_msg, env_msg)  # one sender: an exact copy
        else:
            np.testing.assert_allclose(torch_msg, env_msg, rtol=1e-6, atol=1e-6)
        np.testing.assert_array_equal(torch_msg[~arrived], 0.0)
        delivered += int(arrived.sum())
    assert delivered > 0
    assert step.result.inputs.message.requires_grad or not arrived.any()


@pytest.mark.parametrize(
    "message_grad,message_head,message_tokens",
    [
        (True, False, 0),
        (False, False, 0),
        (True, True, 0),
        (False, True, 0),
        (True, False, 2),
        (False, False, 2),
    ],
)
def test_gradient_reaches_the_sender_only_through_differentiable_messages(
    tiny_world, message_grad, message_head, message_tokens
):
    """Leader variant: agent_1 hears no instruction, so the instruction's word embeddings can
    reach agent_1's loss only through agent_0's messages."""
    import torch.nn.functional as F

    backbone, core, episodes = _rollout_parts(
        tiny_world,
        message_grad=message_grad,
        budget=None,
        message_head=message_head,
        message_tokens=message_tokens,
    )
    loss = 0.0
    words: set[int] = set()
    for t, step in enumerate(episodes):
        receiver = step.active.clone()
        receiver[0::2] = False  # agent_1 rows only (N = 2)
        if t >= 1 and receiver.any():
            ce = F.cross_entropy(step.result.output.logits, step.teacher, reduction="none")
            loss = loss + ce[receiver].sum()
        words |= set(np.unique(episodes.obs["instruction"][:, 0]).tolist()) - {0}
    loss.backward()
    grad = backbone.encoder.embedding.weight.grad
    reached = grad is not None and float(grad[sorted(words)].abs().sum()) > 0
    assert reached == message_grad
    if message_head:  # the learned head is trained only by what its messages do to the partner
        head = backbone.message_head.weight.grad
        assert (head is not None and float(head.abs().sum()) > 0) == message_grad
    if message_tokens:  # likewise the token queries, and the receiver reads through its attention
        queries = backbone.message_queries.grad
        assert (queries is not None and float(queries.abs().sum()) > 0) == message_grad
        assert float(backbone.attention.key.weight.grad.abs().sum()) > 0


def test_message_tokens_are_attended_beside_the_instruction(tiny_world):
    """A receiver's context changes with the tokens it hears, and only when a message arrived;
    the attention weights reported stay over its own instruction tokens."""
    import torch

    backbone, core, episodes = _rollout_parts(tiny_world, message_grad=False, budget=None, message_tokens=2)
    assert core.msg_dim == 2 * backbone.config.text_dim
    seen = 0
    for step in episodes:
        inputs = step.result.inputs
        arrived = inputs.message_arrived
        if not arrived.any():
            continue
        memory = episodes.agent._memory
        own = memory.mask.shape[-1]
        assert step.result.output.attention.shape[-1] == own
        state = episodes.agent._state
        other = dataclasses.replace(inputs, message=torch.randn_like(inputs.message))
        with torch.no_grad():
            a = backbone.step(inputs, state, memory).context
            b = backbone.step(other, state, memory).context
        changed = (a - b).abs().sum(dim=1) > 1e-6
        assert torch.equal(changed, arrived)
        seen += 1
        if seen >= 2:
            break
    assert seen


def test_message_memory_keeps_the_last_tokens_heard(tiny_world):
    """With ``message_memory`` one transmission is read at every later step: at budget 1 the
    leader's tokens arrive once, stay in the receiver's state unchanged, and still move its
    context steps later, when nothing arrives; an agent that heard nothing reads nothing."""
    import torch

    backbone, core, episodes = _rollout_parts(
        tiny_world, message_grad=False, budget=1, message_tokens=2, message_memory=True
    )
    first: dict[int, torch.Tensor] = {}
    later = 0
    for step in episodes:
        inputs, state, memory = step.result.inputs, episodes.agent._state, episodes.agent._memory
        silent = ~inputs.message_arrived & step.result.active
        # The state a step runs on holds what arrived at earlier steps.
        assert torch.equal(state.heard_any, torch.tensor([r in first for r in range(len(silent))]))
        for row, tokens in first.items():
            assert torch.equal(state.heard[row], tokens)
        for row in torch.nonzero(inputs.message_arrived).flatten().tolist():
            assert row not in first  # budget 1: one delivery per receiver and episode
            first[row] = inputs.message[row].clone()
        other = dataclasses.replace(state, heard=torch.randn_like(state.heard))
        with torch.no_grad():
            a = backbone.step(inputs, state, memory).context
            b = backbone.step(inputs, other, memory).context
        changed = (a - b).abs().sum(dim=1) > 1e-6
        assert torch.equal(changed & silent, state.heard_any & silent)
        later += int((state.heard_any & silent).sum())
    assert first and later  # the tokens were read on steps where nothing arrived


def test_message_memory_needs_message_tokens():
    from agents.models import BackboneConfig

    with pytest.raises(ConfigError, match="message_memory"):
        BackboneConfig(message_memory=True)


def test_partner_heading_uniform_is_a_fixed_horizontal_draw(unseen_world):
    kw = dict(split="val_unseen", num_agents=3)
    arrival = VectorCoopVLN(unseen_world, 2, EnvConfig(**kw), seed=0).episode_tables
    uniform = VectorCoopVLN(
        unseen_world, 2, EnvConfig(partner_heading="uniform", **kw), seed=5
    ).episode_tables
    again = VectorCoopVLN(unseen_world, 2, EnvConfig(partner_heading="uniform", **kw), seed=9).episode_tables
    np.testing.assert_array_equal(uniform.start_view, again.start_view)  # no RNG of the env involved
    np.testing.assert_array_equal(uniform.start_node, arrival.start_node)
    np.testing.assert_array_equal(
        uniform.start_view[:, 0], arrival.start_view[:, 0]
    )  # the instruction's frame
    later = uniform.start_view[:, 1:]
    assert ((later >= 12) & (later < 24)).all()
    assert (later != arrival.start_view[:, 1:]).any()  # no longer facing along the path
    from coopvln_env.core.tables import uniform_start_view

    ep = unseen_world.episodes("val_unseen")[0]
    draws = [uniform_start_view(dataclasses.replace(ep, instr_id=f"x_{i}"), 1) - 12 for i in range(1200)]
    counts = np.bincount(draws, minlength=12)
    assert counts.min() > 60 and counts.max() < 140  # uniform over the 12 headings (expected 100)
    # Keyed by (instruction id, agent) alone: the same episode in another world object or another
    # position of the split faces the same way, and agents 1 and 2 of one episode draw apart.
    moved = dataclasses.replace(ep, path=ep.path, split="train")
    assert uniform_start_view(moved, 1) == uniform_start_view(ep, 1)
    views = {
        uniform_start_view(dataclasses.replace(ep, instr_id=f"y_{i}"), k) for i in range(40) for k in (1, 2)
    }
    assert len(views) > 6  # not a constant
    with pytest.raises(ConfigError, match="partner_heading"):
        EnvConfig(partner_heading="north")


# ------------------------------------------------------------------ configs and CLI
def _cli_config(*argv: str):
    from agents.cli import build_parser
    from agents.commands.train import train_config_from_flags
    from agents.training import TrainConfig

    args = build_parser().parse_args(["train", *argv])
    return train_config_from_flags(args, TrainConfig.quick() if args.quick else TrainConfig())


def test_variant_flags_reach_the_train_config():
    from agents.training import TrainConfig
    from agents.training.recipes import RECIPES, configure

    quick = TrainConfig.quick()
    cfg = _cli_config("--quick", "--instruction-access", "leader", "--message-head")
    assert cfg.instruction_access == "leader" and cfg.recipe == RECIPES["leader"].tag
    assert (cfg.phase1_messages, cfg.partner_heading, cfg.phase1_mode) == ("always", "uniform", "mixed")
    assert cfg.message_grad and cfg.phase1_updates == RECIPES["leader"].min_phase1_updates
    assert cfg.model.message_head and not cfg.model.message_tokens  # a head was asked for: no tokens
    assert not cfg.model.message_memory  # no tokens to keep
    split = _cli_config("--quick", "--instruction-access", "split")
    assert split.model.message_tokens == RECIPES["split"].message_tokens > 0
    assert split.model.msg_dim == split.model.message_tokens * split.model.text_dim
    assert split.model.message_memory == RECIPES["split"].message_memory
    assert not _cli_config("--instruction-access", "split", "--no-message-memory").model.message_memory
    # Flags win over the recipe.
    cfg = _cli_config(
        "--instruction-access", "leader", "--partner-heading", "arrival", "--message-tokens", "0"
    )
    assert cfg.partner_heading == "arrival" and cfg.model == TrainConfig().model
    assert _cli_config("--instruction-access", "leader", "--no-message-grad").message_grad is False
    assert _cli_config("--instruction-access", "leader", "--message-memory").model.message_memory
    assert _cli_config("--instruction-access", "leader", "--recipe", "none") == TrainConfig(
        instruction_access="leader"
    )
    # Without a guided access: the flags only, no recipe.
    assert _cli_config("--label-rule", "sender", "--phase1-messages", "random") == TrainConfig(
        label_rule="sender", phase1_messages="random"
    )
    assert _cli_config() == TrainConfig() and _cli_config("--quick") == quick  # the paper: unchanged
    assert _cli_config("--instruction-access", "none") == TrainConfig(instruction_access="none")
    assert _cli_config("--recipe", "instruction-free").instruction_access == "none"
    with pytest.raises(ConfigError, match="message_memory"):
        _cli_config("--message-memory")
    with pytest.raises(ConfigError, match="recipe 'split' is for"):
        _cli_config("--instruction-access", "leader", "--recipe", "split")
    with pytest.raises(ConfigError, match="label_rule"):
        TrainConfig(label_rule="receiver")
    # The CLI's config is the Python API's: configure(base, recipe, **the flags' choices).
    for argv, recipe, choices in (
        (("--quick", "--instruction-access", "leader"), "leader", {}),
        (
            ("--quick", "--instruction-access", "split", "--label-rule", "sender"),
            "split",
            {"label_rule": "sender"},
        ),
        (("--quick", "--recipe", "leader", "--message-tokens", "2"), "leader", {"message_tokens": 2}),
    ):
        assert _cli_config(*argv) == configure(quick, recipe, **choices), argv


RECIPE_CONTENT = {
    "paper@1": "d4594d501cf8",
    "leader@1": "1adf3848a3cc",
    "split@1": "f31966e63cfb",
    "instruction-free@1": "8105ea3dddc6",
}
"""A short hash of each recipe version's choices: changing a choice without bumping the version fails."""


def _recipe_hash(r) -> str:
    import hashlib
    import json

    content = {f.name: getattr(r, f.name) for f in dataclasses.fields(r)} | {"train": dict(r.train)}
    return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()[:12]


def test_a_recipe_choice_cannot_change_without_a_new_version():
    from agents.training.recipes import RECIPES

    got = {r.tag: _recipe_hash(r) for r in RECIPES.values()}
    assert got == RECIPE_CONTENT, (
        "a recipe's choices changed: give it a new version (and a new line here); results made with "
        f"the old version must stay told apart. Now: {got}"
    )


def test_cli_and_python_api_train_the_same_recipe(tmp_path):
    """``coopvln train --instruction-access leader`` and ``train(world, configure(..., "leader"))``."""
    import json

    from agents.cli import main
    from agents.training import TrainConfig, train
    from agents.training.recipes import configure
    from coopvln_env.worlds import load_world

    argv = ["train", "--quick", "--instruction-access", "leader", "--phase1-updates", "4", "--phases", "1"]
    assert main([*argv, "--out", str(tmp_path / "cli")]) == 0
    cfg = configure(TrainConfig.quick(), "leader", phase1_updates=4)
    train(load_world(), cfg, tmp_path / "api", phases=(1,))

    def read(run: str, name: str) -> str:
        return (tmp_path / run / name).read_text()

    def strip(text: str) -> list[dict]:
        return [{k: v for k, v in json.loads(x).items() if "time" not in k} for x in text.splitlines()]

    assert json.loads(read("cli", "config.json")) == json.loads(read("api", "config.json"))
    assert strip(read("cli", "metrics.jsonl")) == strip(read("api", "metrics.jsonl"))


def test_paper_defaults_are_unchanged():
    from agents.models import BackboneConfig
    from agents.training import TrainConfig

    cfg = TrainConfig()
    assert (cfg.instruction_access, cfg.phase1_messages, cfg.label_rule) == ("all", "off", "paper")
    assert not cfg.message_grad and not cfg.finished_can_send and not BackboneConfig().message_head
    assert cfg.partner_heading == "arrival" and BackboneConfig().message_tokens == 0
    env = EnvConfig()
    assert env.instruction_access == "all" and not env.finished_can_send
    assert env.partner_heading == "arrival"


def test_a_benchmark_made_before_the_variant_fields_still_matches():
    from agents.benchmark.spec import _with_new_defaults
    from agents.training import TrainConfig

    now = TrainConfig.quick().to_dict()
    old = {k: v for k, v in now.items() if k not in ("instruction_access", "label_rule", "message_grad")}
    old["model"] = {k: v for k, v in now["model"].items() if k != "message_head"}
    assert _with_new_defaults(old, now) == now
    leader = TrainConfig.quick(instruction_access="leader").to_dict()
    assert _with_new_defaults(old, leader) != leader  # a variant is other settings
