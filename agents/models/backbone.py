"""The navigation backbone of the paper (Section 4.1), one step at a time, batch-first.

Per agent and step t::

    q(t)  = [W_v o(t); h(t-1)]                    (or W_v o(t) alone, ``query="view"``)
    c(t)  = tanh(W_o [Attn(q(t), instruction tokens); W_v o(t)])       CrossModalAttention
    m(t)  = W_m msg(t) if a message arrived else 0                       partner messages
    h(t)  = GRUCell([c(t); m(t); emb(a(t-1))], h(t-1))
    s_k   = <h(t), W_c [cand_k; angle_k]>  for k < K,   s_K = <h(t), e_STOP>
    logits = s masked by move_mask (illegal moves get -1e9, never chosen)

The message an agent broadcasts at t is its context c(t) (``msg_dim == context_dim``). The
environment already averages the messages that arrive; ``message_arrived`` says whether any
did, so that "no message" is an exact zero and not the bias of W_m.

The previous action a(t-1) is embedded from what the agent chose: the feature and angle of
the chosen candidate (relative to the heading at t-1, i.e. "where I went"), plus a learned
vector for its kind (episode start / move / STOP). A plain index embedding would be
meaningless here, since candidate slot k is a different direction at every viewpoint.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import torch
from torch import Tensor, nn

from agents.models.config import BackboneConfig
from agents.models.encoders import InstructionEncoder, build_encoder
from coopvln_env.errors import ConfigError

MASKED_LOGIT = -1e9
"""Logit of an illegal move: finite (so entropies stay finite) and never the argmax."""

KIND_START, KIND_MOVE, KIND_STOP = 0, 1, 2


@dataclass
class StepInputs:
    """One step of observations for a flat batch of B agents (tensors on the model's device).

    Attributes:
        view: (B, D) feature of the view each agent faces.
        candidates: (B, K, D) features of the candidate views (zero rows past the last).
        candidate_angles: (B, K, A) angle features of the candidates.
        move_mask: (B, K+1) bool, True for legal moves (STOP at index K).
        message: (B, M) mean of the partner messages that arrived (zeros if none).
        message_arrived: (B,) bool, whether any partner message arrived this step.
        messages: (B, N-1, M) the inbox as one row per partner (``addressing="direct"``), or
            None; read only with ``BackboneConfig.message_aggregation="attention"``.
        messages_from: (B, N-1) bool, which of those rows arrived (with ``messages``).
    """

    view: Tensor
    candidates: Tensor
    candidate_angles: Tensor
    move_mask: Tensor
    message: Tensor
    message_arrived: Tensor
    messages: Tensor | None = None
    messages_from: Tensor | None = None


@dataclass
class InstructionMemory:
    """Keys, values and mask of the encoded instruction (computed once per episode)."""

    keys: Tensor
    values: Tensor
    mask: Tensor

    def select(self, rows: Tensor) -> InstructionMemory:
        return InstructionMemory(self.keys[rows], self.values[rows], self.mask[rows])


@dataclass
class RecurrentState:
    """What a backbone carries from one step to the next, for B agents.

    Attributes:
        hidden: (B, H) GRU hidden state h(t-1).
        prev_action: (B, D+A) feature and angle of the candidate chosen at t-1 (zeros at the
            episode start and after STOP).
        prev_kind: (B,) int64 kind of a(t-1): 0 start, 1 move, 2 STOP.
        heard: (B, M) the last message tokens received, zeros before the first (only with
            ``BackboneConfig.message_memory``; else None).
        heard_any: (B,) bool, whether any message has arrived this episode (with ``heard``).
    """

    hidden: Tensor
    prev_action: Tensor
    prev_kind: Tensor
    heard: Tensor | None = None
    heard_any: Tensor | None = None

    def fields(self) -> dict[str, Tensor]:
        """The state's tensors by name (the optional message memory only when it is kept)."""
        out = {"hidden": self.hidden, "prev_action": self.prev_action, "prev_kind": self.prev_kind}
        if self.heard is not None:
            out["heard"], out["heard_any"] = self.heard, self.heard_any
        return out

    def map(self, fn) -> RecurrentState:
        """A state of ``fn(name, tensor)`` for each tensor (detach, scatter, select)."""
        return RecurrentState(**{name: fn(name, t) for name, t in self.fields().items()})


@dataclass
class StepOutput:
    """What one backbone step produces for B agents.

    Attributes:
        logits: (B, K+1) masked move logits.
        hidden: (B, H) new hidden state h(t) (the gate's input).
        context: (B, C) context c(t) (the message to broadcast, unless ``message`` is set).
        attention: (B, heads, L') attention weights over the instruction tokens.
        message: (B, C) the learned message of ``BackboneConfig.message_head`` (else None).
        heard, heard_any: the message memory after this step (``message_memory``; else None).
        address: (B, N) p(to_k) of ``BackboneConfig.address_head``, set by the agent under
            ``addressing="direct"`` (:meth:`NavBackbone.address`); else None.
    """

    logits: Tensor
    hidden: Tensor
    context: Tensor
    attention: Tensor
    message: Tensor | None = None
    heard: Tensor | None = None
    heard_any: Tensor | None = None
    address: Tensor | None = None

    @property
    def outgoing(self) -> Tensor:
        """What the agent broadcasts: the learned message, or the context c(t) (the paper)."""
        return self.context if self.message is None else self.message


class CrossModalAttention(nn.Module):
    """Scaled dot-product attention of a visual query over instruction tokens.

    Keys and values are projected once per episode (:meth:`memory`); each step only projects
    the query. The output is the context c(t) = tanh(W_o [attended text; visual]), the
    language-conditioned visual representation the paper broadcasts.

    Args:
        query_dim: width of the query vector.
        visual_dim: width of the visual part concatenated to the attended text.
        text_dim: width of the token states (and of keys/values).
        context_dim: width of the output context.
        num_heads: attention heads (must divide ``text_dim``).
    """

    def __init__(self, query_dim: int, visual_dim: int, text_dim: int, context_dim: int, num_heads: int = 1):
        super().__init__()
        if text_dim % num_heads:
            raise ConfigError(f"num_heads ({num_heads}) must divide text_dim ({text_dim})")
        self.num_heads = num_heads
        self.head_dim = text_dim // num_heads
        self.query = nn.Linear(query_dim, text_dim)
        self.key = nn.Linear(text_dim, text_dim, bias=False)
        self.value = nn.Linear(text_dim, text_dim, bias=False)
        self.out = nn.Linear(text_dim + visual_dim, context_dim)

    def memory(self, states: Tensor, mask: Tensor) -> InstructionMemory:
        """Project token states (B, L, T) once into keys and values (B, heads, L, T/heads)."""
        b, length, _ = states.shape
        keys = self.key(states).view(b, length, self.num_heads, self.head_dim).transpose(1, 2)
        values = self.value(states).view(b, length, self.num_heads, self.head_dim).transpose(1, 2)
        return InstructionMemory(keys, values, mask)

    def forward(self, query: Tensor, visual: Tensor, memory: InstructionMemory) -> tuple[Tensor, Tensor]:
        """Attend with ``query`` (B, Q) over ``memory``; return (context (B, C), weights (B, heads, L))."""
        b = query.shape[0]
        q = self.query(query).view(b, self.num_heads, 1, self.head_dim)
        scores = (q @ memory.keys.transpose(-1, -2)).squeeze(2) / self.head_dim**0.5  # (B, heads, L)
        scores = scores.masked_fill(~memory.mask[:, None, :], MASKED_LOGIT)
        weights = torch.softmax(scores, dim=-1)
        attended = (weights.unsqueeze(2) @ memory.values).squeeze(2).reshape(b, -1)  # (B, T)
        context = torch.tanh(self.out(torch.cat([attended, visual], dim=-1)))
        return context, weights


class NavBackbone(nn.Module):
    """Instruction encoder + CrossModalAttention + message aggregation + GRUCell + dot-product head.

    Args:
        config: every size and switch (:class:`BackboneConfig`).
        encoder: the instruction encoder; default: the one ``config.encoder`` names.
        itos: vocabulary id -> word list (only for ``encoder="minilm"``).
        device: where the module lives.
    """

    def __init__(
        self,
        config: BackboneConfig,
        encoder: InstructionEncoder | None = None,
        itos: Sequence[str] | None = None,
        device: str | torch.device = "cpu",
    ):
        super().__init__()
        self.config = config
        c = config
        self.encoder = encoder if encoder is not None else build_encoder(c, itos=itos, device=device)
        # A pretrained encoder has its own width; a learned one already outputs text_dim.
        self.text_proj: nn.Module = (
            nn.Identity()
            if self.encoder.out_dim == c.text_dim
            else nn.Linear(self.encoder.out_dim, c.text_dim)
        )
        self.view_proj = nn.Linear(c.feature_dim, c.hidden_dim)
        query_dim = c.hidden_dim * (2 if c.query == "view+hidden" else 1)
        self.attention = CrossModalAttention(
            query_dim, c.hidden_dim, c.text_dim, c.context_dim, c.attention_heads
        )
        self.msg_proj = nn.Linear(c.msg_dim, c.msg_hidden_dim)
        self.action_proj = nn.Linear(c.feature_dim + c.angle_dim, c.action_dim)
        self.action_kind = nn.Embedding(3, c.action_dim)
        self.gru = nn.GRUCell(c.context_dim + c.msg_hidden_dim + c.action_dim, c.hidden_dim)
        self.candidate_proj = nn.Linear(c.feature_dim + c.angle_dim, c.hidden_dim)
        self.stop_embedding = nn.Parameter(torch.randn(c.hidden_dim) * c.hidden_dim**-0.5)
        self.role = nn.Embedding(c.max_agents, c.hidden_dim) if c.role_embedding else None
        if self.role is not None:
            nn.init.normal_(self.role.weight, std=0.1)
        self.dropout = nn.Dropout(c.dropout)
        # Built last, and only when asked: the paper's modules keep their initialisation draws.
        self.message_head = nn.Linear(c.text_dim + c.context_dim, c.context_dim) if c.message_head else None
        self.message_queries: nn.Parameter | None = None
        if c.message_tokens:
            self.message_queries = nn.Parameter(torch.randn(c.message_tokens, c.text_dim) * c.text_dim**-0.5)
            self.message_token_out = nn.Linear(c.text_dim + c.context_dim, c.text_dim)
        if c.message_aggregation == "attention":  # TarMAC: receiver query, message signatures
            self.message_query = nn.Linear(c.hidden_dim, c.msg_hidden_dim)
            self.message_key = nn.Linear(c.msg_dim, c.msg_hidden_dim)
        self.recipient: nn.Embedding | None = None
        if c.address_head:
            self.recipient = nn.Embedding(c.max_agents, c.hidden_dim)
            self.address_net = nn.Sequential(
                nn.Linear(2 * c.hidden_dim, c.hidden_dim), nn.ReLU(), nn.Linear(c.hidden_dim, 1)
            )
            nn.init.constant_(self.address_net[-1].bias, 2.0)  # starts near a broadcast (p ~ 0.88)
        if not self.encoder.trainable:
            for p in self.encoder.parameters():
                p.requires_grad_(False)
        self.to(device)

    @property
    def device(self) -> torch.device:
        return self.view_proj.weight.device

    def encode_instruction(self, tokens: Tensor, mask: Tensor) -> InstructionMemory:
        """Encode a batch of instructions (B, L) into the attention's keys and values."""
        if self.encoder.trainable:
            states, out_mask = self.encoder(tokens, mask.bool())
        else:
            with torch.no_grad():
                states, out_mask = self.encoder(tokens, mask.bool())
        states = self.dropout(self.text_proj(states))
        return self.attention.memory(states, out_mask)

    def initial_state(self, batch: int, agent_index: Tensor | None = None) -> RecurrentState:
        """h(0) (the role vector of each agent index, or zeros) and a 'start' previous action."""
        c = self.config
        dev = self.device
        if self.role is not None and agent_index is not None:
            hidden = self.role(agent_index.to(dev).clamp(max=c.max_agents - 1))
        else:
            hidden = torch.zeros(batch, c.hidden_dim, device=dev)
        heard = heard_any = None
        if c.message_memory:
            heard = torch.zeros(batch, c.message_width, device=dev)
            heard_any = torch.zeros(batch, dtype=torch.bool, device=dev)
        return RecurrentState(
            hidden=hidden,
            prev_action=torch.zeros(batch, c.feature_dim + c.angle_dim, device=dev),
            prev_kind=torch.full((batch,), KIND_START, dtype=torch.long, device=dev),
            heard=heard,
            heard_any=heard_any,
        )

    def step(self, inputs: StepInputs, state: RecurrentState, memory: InstructionMemory) -> StepOutput:
        """One step for B agents: context, message, GRU update, masked candidate logits."""
        if self.config.message_aggregation == "attention" and inputs.messages is not None:
            inputs = replace(inputs, message=self.aggregate_messages(inputs, state.hidden))
        view = self.dropout(self.view_proj(inputs.view))
        query = torch.cat([view, state.hidden], dim=-1) if self.config.query == "view+hidden" else view
        own_tokens = memory.mask.shape[-1]
        if self.message_queries is not None:
            tokens, heard = self.heard_tokens(inputs, state)
            memory = self._with_message_tokens(memory, tokens, heard)
        context, weights = self.attention(query, view, memory)
        weights = weights[..., :own_tokens]
        msg = self.msg_proj(inputs.message) * inputs.message_arrived.to(view.dtype)[:, None]
        is_move = (state.prev_kind == KIND_MOVE).to(view.dtype)[:, None]
        action = self.action_proj(state.prev_action) * is_move + self.action_kind(state.prev_kind)
        hidden = self.gru(torch.cat([self.dropout(context), msg, action], dim=-1), state.hidden)
        cand = torch.cat([self.dropout(inputs.candidates), inputs.candidate_angles], dim=-1)
        phi = self.candidate_proj(cand)  # (B, K, H)
        scores = torch.einsum("bh,bkh->bk", hidden, phi)
        stop = hidden @ self.stop_embedding
        logits = torch.cat([scores, stop[:, None]], dim=-1).masked_fill(~inputs.move_mask, MASKED_LOGIT)
        out = StepOutput(logits=logits, hidden=hidden, context=context, attention=weights)
        if self.message_head is not None:
            out.message = torch.tanh(self.message_head(torch.cat([pooled_values(memory), context], dim=-1)))
        if self.message_queries is not None:
            out.message = self._message_tokens(memory, context, own_tokens)
            if state.heard is not None:
                out.heard, out.heard_any = tokens, heard
        return out

    def aggregate_messages(self, inputs: StepInputs, hidden: Tensor) -> Tensor:
        """(B, M) the inbox rows averaged by attention (``message_aggregation="attention"``).

        TarMAC-style: every row's signature is a key projected from its contents (the channel
        carries the message alone, so the sender's signature is a learned function of what it
        sent), the receiver's query is projected from its h(t-1), and the weights are a softmax
        over the rows that arrived; rows that did not arrive get weight 0, and an empty inbox
        gives zeros. One arrived row is returned exactly (its weight is 1).
        """
        rows, arrived = inputs.messages, inputs.messages_from
        if arrived is None:
            arrived = rows.abs().sum(dim=-1) > 0
        rows = rows.to(hidden.dtype)
        query = self.message_query(hidden)  # (B, d)
        keys = self.message_key(rows)  # (B, N-1, d)
        scores = torch.einsum("bd,bpd->bp", query, keys) / keys.shape[-1] ** 0.5
        scores = scores.masked_fill(~arrived, MASKED_LOGIT)
        weights = torch.softmax(scores, dim=-1) * arrived.to(hidden.dtype)
        return torch.einsum("bp,bpm->bm", weights, rows)

    def address(self, hidden: Tensor, num_agents: int) -> Tensor:
        """(B, N) p(to_k): the address head's per-recipient sigmoid over [h(t); slot k embedding].

        The sender's own slot is computed too (the env ignores that bit).
        """
        if self.recipient is None:
            raise ConfigError("NavBackbone.address needs BackboneConfig.address_head=True")
        b = hidden.shape[0]
        slots = self.recipient(
            torch.arange(num_agents, device=hidden.device).clamp(max=self.config.max_agents - 1)
        )
        pairs = torch.cat(
            [hidden[:, None, :].expand(b, num_agents, -1), slots[None].expand(b, -1, -1)], dim=-1
        )
        return torch.sigmoid(self.address_net(pairs).squeeze(-1))

    def heard_tokens(self, inputs: StepInputs, state: RecurrentState) -> tuple[Tensor, Tensor]:
        """(B, M) message tokens a receiver attends to this step, and (B,) whether it has any:
        the ones that arrived now, or with ``message_memory`` the last ones heard before."""
        if state.heard is None:
            return inputs.message, inputs.message_arrived
        arrived = inputs.message_arrived
        tokens = torch.where(arrived[:, None], inputs.message.to(state.heard.dtype), state.heard)
        return tokens, arrived | state.heard_any

    def _message_tokens(self, memory: InstructionMemory, context: Tensor, own_tokens: int) -> Tensor:
        """(B, k*T) the k message tokens: learned queries pooled over the agent's own instruction.

        Only the agent's own tokens are pooled (not messages it received), so a message never
        relays a partner's message: what it says comes from this agent's instruction and context.
        """
        b = context.shape[0]
        keys = memory.keys[..., :own_tokens, :].transpose(1, 2).reshape(b, own_tokens, -1)  # (B, L, T)
        values = memory.values[..., :own_tokens, :].transpose(1, 2).reshape(b, own_tokens, -1)
        scores = torch.einsum("kt,blt->bkl", self.message_queries, keys) / keys.shape[-1] ** 0.5
        scores = scores.masked_fill(~memory.mask[:, None, :own_tokens], MASKED_LOGIT)
        pooled = torch.softmax(scores, dim=-1) @ values  # (B, k, T)
        ctx = context[:, None, :].expand(-1, pooled.shape[1], -1)
        return torch.tanh(self.message_token_out(torch.cat([pooled, ctx], dim=-1))).reshape(b, -1)

    def _with_message_tokens(
        self, memory: InstructionMemory, message: Tensor, arrived: Tensor
    ) -> InstructionMemory:
        """The instruction memory with the received message's k tokens appended (masked if none came)."""
        b, k = message.shape[0], self.config.message_tokens
        tokens = message.reshape(b, k, -1).to(memory.keys.dtype)
        extra = self.attention.memory(tokens, arrived[:, None].expand(b, k))
        return InstructionMemory(
            torch.cat([memory.keys, extra.keys], dim=2),
            torch.cat([memory.values, extra.values], dim=2),
            torch.cat([memory.mask, extra.mask], dim=-1),
        )

    def next_state(self, inputs: StepInputs, output: StepOutput, moves: Tensor) -> RecurrentState:
        """The recurrent state after taking ``moves`` (B,) int64.

        Args:
            inputs: the observation the moves were chosen on (for the chosen candidate's features).
            output: the step's output (its hidden state is carried).
            moves: the move index each agent took (K = STOP).
        """
        k = self.config.max_candidates
        is_stop = moves >= k
        idx = moves.clamp(max=k - 1)
        rows = torch.arange(moves.shape[0], device=moves.device)
        feat = torch.cat([inputs.candidates[rows, idx], inputs.candidate_angles[rows, idx]], dim=-1)
        feat = feat * (~is_stop).to(feat.dtype)[:, None]
        kind = torch.where(is_stop, KIND_STOP, KIND_MOVE)
        return RecurrentState(
            hidden=output.hidden,
            prev_action=feat,
            prev_kind=kind,
            heard=output.heard,
            heard_any=output.heard_any,
        )


def pooled_values(memory: InstructionMemory) -> Tensor:
    """(B, T) mean of the instruction's value vectors over its real tokens (all heads joined)."""
    m = memory.mask[:, None, :, None].to(memory.values.dtype)  # (B, 1, L, 1)
    pooled = (memory.values * m).sum(dim=2) / m.sum(dim=2).clamp(min=1.0)  # (B, heads, T/heads)
    return pooled.reshape(pooled.shape[0], -1)


def merge_state(keep: Tensor, new: RecurrentState, old: RecurrentState) -> RecurrentState:
    """Row-wise select: ``new`` where ``keep`` (B,) is True, else ``old`` (differentiable)."""
    olds = old.fields()
    return new.map(lambda name, t: torch.where(keep.reshape((-1,) + (1,) * (t.dim() - 1)), t, olds[name]))


def masked_entropy(logits: Tensor) -> Tensor:
    """Entropy (nats) of the softmax over the legal moves of masked logits (B, K+1) -> (B,)."""
    logp = torch.log_softmax(logits, dim=-1)
    return -(logp.exp() * logp).sum(dim=-1)
