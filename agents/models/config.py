"""Sizes and switches of the navigation backbone, in one frozen dataclass.

Every width of every layer is a field here, so that a checkpoint's ``config.json`` is enough
to rebuild the exact module (and a mismatch is detected field by field, not as a shape
error deep inside ``load_state_dict``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from agents.options import MESSAGE_AGGREGATIONS  # noqa: F401  (re-exported)
from coopvln_env.errors import ConfigError

ENCODER_KINDS = ("gru", "transformer", "minilm")
QUERY_KINDS = ("view", "view+hidden")


@dataclass(frozen=True)
class BackboneConfig:
    """Configuration of :class:`agents.models.NavBackbone`.

    Attributes:
        feature_dim: width D of a view feature (the environment's ``view``/``candidates``).
        angle_dim: width A of the angle features (``candidate_angles``; 4 in this project).
        max_candidates: K, the number of candidate slots; STOP is move index K.
        vocab_size: size of the instruction vocabulary (token id 0 is ``<PAD>``).
        msg_dim: width M of a message on the channel: what an agent broadcasts, so it must equal
            :attr:`message_width` (checked): ``context_dim`` (the context c(t), the paper), or
            ``message_tokens * text_dim``.
        hidden_dim: width of the GRU hidden state h(t) and of the candidate projections.
        context_dim: width of the cross-modal context c(t) (= the broadcast message).
        word_dim: width of the learned word embeddings (gru/transformer encoders).
        text_dim: width of the encoded instruction tokens after the encoder's projection
            (the keys/values of CrossModalAttention).
        msg_hidden_dim: width of the projected partner message m(t) fed to the GRU.
        action_dim: width of the previous-action embedding.
        encoder: instruction encoder: ``"gru"`` (learned embeddings + bidirectional GRU),
            ``"transformer"`` (learned embeddings + a small transformer) or ``"minilm"``
            (the frozen pretrained all-MiniLM-L6-v2 token embeddings, optional package).
        encoder_layers: GRU or transformer layers of the instruction encoder.
        encoder_heads: attention heads of the transformer encoder.
        attention_heads: heads of CrossModalAttention (must divide ``text_dim``).
        query: what queries the instruction: ``"view"`` (the projected current view feature,
            as in the paper) or ``"view+hidden"`` (view and h(t-1); lets the agent track its
            progress through the instruction, which a view alone cannot).
        max_instruction_len: positions of the transformer encoder's learned position table.
        dropout: dropout on word embeddings, view features and the context (training only).
        role_embedding: learn one initial hidden state per agent index (agent_0 walks the whole
            path, agent_1 starts at its midpoint: the roles differ). False: h(0) = 0 for all.
        max_agents: rows of the role table (only with ``role_embedding``).
        minilm_mode: ``"tokens"`` (wordpiece-level embeddings, the attention has something to
            attend over) or ``"sentence"`` (the pooled sentence embedding as a 1-token sequence).
        message_head: broadcast a learned message ``tanh(W [mean instruction state; c(t)])``
            instead of the context c(t) (False: the paper). The context carries little of the
            instruction (it is what the agent needs to act now); a variant in which the
            partner's message is the only route to the instruction needs more of it.
        message_tokens: 0 (the paper: one message vector into the GRU), or k > 0: the message is
            k instruction-space tokens, each a learned query's attention pool over the sender's
            instruction with its context (``tanh(W [pool_i; c(t)])``), and a receiver attends over
            them beside its own instruction tokens, by the same cross-modal attention. A guided
            agent then reads its partner's message the way an instructed agent reads words.
        message_memory: with ``message_tokens``, a receiver keeps the last tokens it heard in its
            attention memory until newer ones arrive (False: only during the step they arrive).
            A message is then heard once and read at every later step, as a radio operator
            writes it down, so one transmission can inform the rest of the episode.
        message_aggregation: how a receiver combines the messages of several partners:
            ``"mean"`` (the env's average, CommNet; the paper) or ``"attention"`` (TarMAC-style:
            each arrived message gets a learned signature, a key projected from its contents, the
            receiver's query is projected from its h(t-1), and the inbox rows are averaged with
            the softmax weights, masked where nothing arrived). Attention reads the per-partner
            inbox ``messages`` of ``addressing="direct"``; with one partner (N = 2) both are the
            same message.
        address_head: a sender head for the ``to`` mask of ``addressing="direct"``: a per-partner
            sigmoid of an MLP over [h(t); recipient slot embedding], ``to_k = p_k > 0.5`` (trained
            end to end, straight-through, with ``TrainConfig.message_grad``). False: every
            message goes to every partner (a broadcast).
    """

    feature_dim: int = 512
    angle_dim: int = 4
    max_candidates: int = 15
    vocab_size: int = 1000
    msg_dim: int = 512
    hidden_dim: int = 512
    context_dim: int = 512
    word_dim: int = 256
    text_dim: int = 512
    msg_hidden_dim: int = 512
    action_dim: int = 128
    encoder: str = "gru"
    encoder_layers: int = 1
    encoder_heads: int = 4
    attention_heads: int = 1
    query: str = "view+hidden"
    max_instruction_len: int = 80
    dropout: float = 0.1
    role_embedding: bool = True
    max_agents: int = 8
    minilm_mode: str = "tokens"
    message_head: bool = False
    message_tokens: int = 0
    message_memory: bool = False
    message_aggregation: str = "mean"
    address_head: bool = False

    def __post_init__(self) -> None:
        positive = [
            f.name for f in dataclasses.fields(self) if f.type in ("int", int) and f.name != "message_tokens"
        ]
        for name in positive:
            if getattr(self, name) <= 0:
                raise ConfigError(f"BackboneConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.encoder not in ENCODER_KINDS:
            raise ConfigError(f"BackboneConfig.encoder must be one of {ENCODER_KINDS}, got {self.encoder!r}")
        if self.query not in QUERY_KINDS:
            raise ConfigError(f"BackboneConfig.query must be one of {QUERY_KINDS}, got {self.query!r}")
        if isinstance(self.message_tokens, bool) or not isinstance(self.message_tokens, int):
            raise ConfigError(f"BackboneConfig.message_tokens must be an int, got {self.message_tokens!r}")
        if not 0 <= self.message_tokens <= 16:
            raise ConfigError(f"BackboneConfig.message_tokens must be in [0, 16], got {self.message_tokens}")
        if self.message_tokens and self.message_head:
            raise ConfigError(
                "BackboneConfig.message_head and message_tokens are two kinds of learned message: set one"
            )
        if not isinstance(self.message_memory, bool):
            raise ConfigError(f"BackboneConfig.message_memory must be a bool, got {self.message_memory!r}")
        if self.message_memory and not self.message_tokens:
            raise ConfigError(
                "BackboneConfig.message_memory keeps received message tokens: set message_tokens"
            )
        if self.message_aggregation not in MESSAGE_AGGREGATIONS:
            raise ConfigError(
                f"BackboneConfig.message_aggregation must be one of {MESSAGE_AGGREGATIONS}, "
                f"got {self.message_aggregation!r}"
            )
        if not isinstance(self.address_head, bool):
            raise ConfigError(f"BackboneConfig.address_head must be a bool, got {self.address_head!r}")
        if self.msg_dim != self.message_width:
            raise ConfigError(
                f"BackboneConfig.msg_dim ({self.msg_dim}) must equal the broadcast width "
                f"({self.message_width}: context_dim, or message_tokens * text_dim); set the env's "
                "msg_dim to it"
            )
        if self.text_dim % self.attention_heads:
            raise ConfigError(
                f"attention_heads ({self.attention_heads}) must divide text_dim ({self.text_dim})"
            )
        if self.encoder == "transformer" and self.text_dim % self.encoder_heads:
            raise ConfigError(f"encoder_heads ({self.encoder_heads}) must divide text_dim ({self.text_dim})")
        if not 0.0 <= self.dropout < 1.0:
            raise ConfigError(f"BackboneConfig.dropout must be in [0, 1), got {self.dropout}")
        if self.minilm_mode not in ("tokens", "sentence"):
            raise ConfigError(
                f"BackboneConfig.minilm_mode must be 'tokens' or 'sentence', got {self.minilm_mode!r}"
            )

    @property
    def message_width(self) -> int:
        """Width of what an agent broadcasts: its context, or ``message_tokens`` text-space tokens."""
        return self.message_tokens * self.text_dim if self.message_tokens else self.context_dim

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready copy (for ``config.json`` and checkpoints)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> BackboneConfig:
        """Inverse of :meth:`to_dict`; an unknown key is a ConfigError naming it."""
        from coopvln_env.config_fields import dataclass_from_mapping

        return dataclass_from_mapping(cls, data)

    def replace(self, **changes: Any) -> BackboneConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)
