"""Environment configuration: one frozen dataclass, every field documented, unknown keys rejected."""

from __future__ import annotations

from dataclasses import dataclass, field

from coopvln_env.config_fields import dataclass_from_mapping, exact_bool, exact_int, finite_float
from coopvln_env.errors import ConfigError
from coopvln_env.options import (  # noqa: F401  (the value sets' home; re-exported here)
    ADDRESSING,
    FEATURE_DTYPES,
    INSTRUCTION_ACCESS,
    MAX_BUDGET,
    PARTNER_HEADINGS,
)

MESSAGE_SOURCES = ("action", "observation", "token")
OBS_MODES = ("features", "indices")
ILLEGAL_MOVE_OPTIONS = ("stay", "raise")
EPISODE_ORDERS = ("random", "sequential")


@dataclass(frozen=True)
class RewardConfig:
    """Reward terms; the defaults follow EnvDrop's shaped reward (VLN-CONVENTIONS section 5).

    Attributes:
        progress: weight of the per-step progress ``d(prev, goal) - d(new, goal)`` in metres.
        success: reward when an agent stops within the success radius of the goal.
        failure: reward when an agent stops elsewhere (a timeout without stop gets no terminal term).
        message_cost: subtracted once per transmitted message (0: communication is free).
    """

    progress: float = 1.0
    success: float = 2.0
    failure: float = -2.0
    message_cost: float = 0.0

    def __post_init__(self) -> None:
        # A string reward would fail only at the first STOP, NaN would poison every return.
        for name in ("progress", "success", "failure", "message_cost"):
            object.__setattr__(self, name, finite_float(getattr(self, name), f"RewardConfig.{name}"))


@dataclass(frozen=True)
class EnvConfig:
    """Every option of the environment (the ParallelEnv, the AEC env and the vectorized core).

    Attributes:
        split: which episode split of the world to run.
        num_agents: N; agent k starts at ``floor(k*T/N)`` of the reference path.
        budget: transmissions each agent may make per episode; None for unlimited.
        max_steps: moves per agent before truncation (20, as in the paper).
        max_candidates: K, the padded number of candidate moves; STOP is move index K.
        msg_dim: M, the message payload width (512, the paper's context size). Ignored with
            ``message_source="observation"``, where M is the feature width D, and with ``"token"``.
        message_source: ``"action"`` (agents send a vector in the ``message`` action field),
            ``"observation"`` (the env broadcasts the sender's current view feature; no ``message``
            field) or ``"token"`` (a learnable discrete channel, as in MPE's speaker-listener: the
            ``message`` field is ``MultiDiscrete([vocab_size] * message_tokens)``, and the receiver
            observes the ids unchanged in ``message_ids``, (N-1, T) int64, one row per partner,
            ``vocab_size`` where nothing arrived; no ``message`` observation).
        obs_mode: ``"features"`` (feature vectors in observations) or ``"indices"`` (rows of
            ``feature_table``, for trainers that gather on the GPU).
        include_panorama: also observe all 36 views (``panorama``, ``panorama_angles``).
        angle_feat_size: A, width of ``[sin h, cos h, sin e, cos e]`` repeated; 4 as in HAMT/DUET.
        instruction_len: L, token ids per instruction (80, as in EnvDrop).
        rewards: reward terms.
        illegal_move: what a masked (padded) move does: ``"stay"`` in place with ``infos["illegal_move"]``,
            or ``"raise"`` an ActionError.
        absorbing: ParallelEnv only: keep finished agents in ``env.agents`` (only STOP legal, reward 0)
            until every agent has finished, as SuperSuit and batched trainers need.
        autoreset: vectorized core only: reset a finished env on the next ``step`` (Gymnasium next-step mode).
        episode_order: ``"random"`` (uniform draws from the seeded generator) or ``"sequential"``
            (episodes in split order, cycling).
        feature_dtype: storage dtype of the features, and of feature observations.
        instruction_access: who observes the instruction: ``"all"`` (the paper), ``"leader"``
            (only agent_0; the others observe all-``<PAD>`` tokens and a zero mask, so they must
            be guided), ``"split"`` (agent k observes only its contiguous share of the
            instruction's sentences; see docs/variants.md) or ``"none"`` (no agent observes it:
            the instruction-free control that measures what the instruction is worth).
        finished_can_send: a stopped agent stays reachable and may keep transmitting within its
            budget while its env runs (False: the paper, a finished agent is silent).
        partner_heading: where agent k >= 1 faces at its start: ``"arrival"`` (the way the
            reference path arrives there, as if it had walked in: a free prior on the next move)
            or ``"uniform"`` (one of the 12 horizontal headings, a fixed draw per episode and
            agent, so that the first move must come from the instruction or a message). Agent 0
            always faces the episode's heading, which its instruction is written from.
        talk_rounds: R, rounds before the first move in which agents may only send: no move is
            taken (``move_mask`` allows only move K, read there as "stay", a no-op), every send
            is charged to the budget, messages arrive with the usual one-step latency, and the
            ``talk_round`` observation (1,) int8 is 1 (the key exists only when R > 0).
            ``max_steps``, ``infos["step"]`` and ``step_fraction`` count moves only.
        addressing: ``"broadcast"`` (every transmission reaches every partner) or ``"direct"``
            (the action gains ``to``, an (N,) 0/1 recipient mask, own bit ignored; a transmission
            reaches only its recipients and costs one unit of budget whatever they are; the
            observation gains ``messages``, (N-1, M) one inbox row per partner).
        vocab_size: V, the ids a token of ``message_source="token"`` takes (0..V-1; V in an
            observation means "no message"); ignored by the other sources.
        message_tokens: T, tokens per transmission with ``message_source="token"``; ignored by
            the other sources. (Not the agents' ``BackboneConfig.message_tokens``, which is how
            many tokens a model turns a received message into.)
    """

    split: str = "train"
    num_agents: int = 2
    budget: int | None = 3
    max_steps: int = 20
    max_candidates: int = 15
    msg_dim: int = 512
    message_source: str = "action"
    obs_mode: str = "features"
    include_panorama: bool = False
    angle_feat_size: int = 4
    instruction_len: int = 80
    rewards: RewardConfig = field(default_factory=RewardConfig)
    illegal_move: str = "stay"
    absorbing: bool = False
    autoreset: bool = True
    episode_order: str = "random"
    feature_dtype: str = "float32"
    instruction_access: str = "all"
    finished_can_send: bool = False
    partner_heading: str = "arrival"
    talk_rounds: int = 0
    addressing: str = "broadcast"
    vocab_size: int = 8
    message_tokens: int = 1

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ConfigError:
            return ConfigError(f"EnvConfig.{name}={getattr(self, name)!r}: {why}")

        def normalise(name: str, check) -> None:
            # Frozen: store the checked Python value (a numpy int would not compare or serialise alike).
            object.__setattr__(self, name, check(getattr(self, name), f"EnvConfig.{name}"))

        if not isinstance(self.split, str) or not self.split:
            raise bad("split", "must be a split name (a non-empty string)")
        for name in (
            "num_agents",
            "max_steps",
            "max_candidates",
            "msg_dim",
            "instruction_len",
            "angle_feat_size",
            "message_tokens",
        ):
            normalise(name, lambda v, what: exact_int(v, what, low=1))
        # One id carries nothing the send bit does not; V itself is the observation's "none".
        normalise("vocab_size", lambda v, what: exact_int(v, what, low=2))
        normalise("talk_rounds", lambda v, what: exact_int(v, what, low=0))
        if self.budget is not None:
            normalise("budget", lambda v, what: exact_int(v, what, low=0))
            if self.budget > MAX_BUDGET:  # larger than any episode can use: None says it
                raise bad("budget", f"must be <= {MAX_BUDGET} (MAX_BUDGET), or None for unlimited")
        for name in ("include_panorama", "absorbing", "autoreset", "finished_can_send"):
            normalise(name, exact_bool)
        if self.instruction_len < 2:
            raise bad("instruction_len", "must hold at least <BOS> and <EOS>")
        if self.angle_feat_size < 4 or self.angle_feat_size % 4:
            raise bad("angle_feat_size", "must be a positive multiple of 4")
        for name, options in (
            ("message_source", MESSAGE_SOURCES),
            ("obs_mode", OBS_MODES),
            ("illegal_move", ILLEGAL_MOVE_OPTIONS),
            ("episode_order", EPISODE_ORDERS),
            ("feature_dtype", FEATURE_DTYPES),
            ("instruction_access", INSTRUCTION_ACCESS),
            ("partner_heading", PARTNER_HEADINGS),
            ("addressing", ADDRESSING),
        ):
            if not isinstance(getattr(self, name), str) or getattr(self, name) not in options:
                raise bad(name, f"must be one of {options}")
        if not isinstance(self.rewards, RewardConfig):
            raise bad("rewards", "must be a RewardConfig")

    @classmethod
    def from_kwargs(cls, **kwargs) -> EnvConfig:
        """Build from keyword options, rejecting unknown keys with the list of known ones."""
        return dataclass_from_mapping(
            cls,
            kwargs,
            "environment option(s)",
            nested={"rewards": lambda r: dataclass_from_mapping(RewardConfig, r, "reward option(s)")},
        )
