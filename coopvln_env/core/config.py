"""Environment configuration: one frozen dataclass, every field documented, unknown keys rejected."""

from __future__ import annotations

from dataclasses import dataclass, field

from coopvln_env.config_fields import dataclass_from_mapping
from coopvln_env.errors import ConfigError

MESSAGE_SOURCES = ("action", "observation")
OBS_MODES = ("features", "indices")
ILLEGAL_MOVE_OPTIONS = ("stay", "raise")
EPISODE_ORDERS = ("random", "sequential")
FEATURE_DTYPES = ("float32", "float16")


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
            ``message_source="observation"``, where M is the feature width D.
        message_source: ``"action"`` (agents send a vector in the ``message`` action field) or
            ``"observation"`` (the env broadcasts the sender's current view feature; no ``message`` field).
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

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ConfigError:
            return ConfigError(f"EnvConfig.{name}={getattr(self, name)!r}: {why}")

        if not isinstance(self.num_agents, int) or self.num_agents < 1:
            raise bad("num_agents", "must be an int >= 1")
        if self.budget is not None and (
            not isinstance(self.budget, int) or isinstance(self.budget, bool) or self.budget < 0
        ):
            raise bad("budget", "must be an int >= 0 or None (unlimited)")
        for name in ("max_steps", "max_candidates", "msg_dim", "instruction_len"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise bad(name, "must be an int >= 1")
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
        ):
            if getattr(self, name) not in options:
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
