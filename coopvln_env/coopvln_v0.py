"""coopvln-v0: bandwidth-constrained cooperative VLN on the Matterport3D navigation graph.

N agents (default 2) follow one R2R instruction on a navigation graph; each may broadcast at
most B messages per episode (default 3), and the env enforces the budget.

Import::

    from coopvln_env import coopvln_v0
    env = coopvln_v0.parallel_env(budget=3)   # ParallelEnv; coopvln_v0.env(...) is the AEC form

| | |
|---|---|
| Actions | Discrete parts in a Dict |
| Parallel API | yes |
| Manual control | no |
| Agents | ``agents = ["agent_0", "agent_1"]`` (``num_agents=N``: ``agent_0 .. agent_{N-1}``) |
| Action shape | ``Dict(move=Discrete(K+1), send=Discrete(2)[, message=Box(M,)])`` |
| Action values | move 0..K-1: a candidate neighbour, K: STOP; send 0/1; message float32 (M,) (token ids with ``message_source="token"``) |
| Observation shape | ``Dict`` of Boxes (below) |
| Observation values | features float32; masks int8 0/1; token ids int64 |

Actions: ``move`` indexes the K=15 padded candidate slots in R2R candidate order, K is STOP (it
ends the agent: removed from ``env.agents`` unless ``absorbing=True``). A padded slot is a no-op
(``infos[agent]["illegal_move"]``) or an error with ``illegal_move="raise"``. ``send=1`` spends one
transmission; with none left it transmits nothing (``infos[agent]["send_blocked"]``). ``message``
(M=``msg_dim``, 512) exists only with ``message_source="action"``; with ``"observation"`` the env
sends the sender's current view feature instead (M = D, the feature width); with ``"token"`` it is
``MultiDiscrete([vocab_size] * message_tokens)``, T discrete ids (below).

Observations (per agent; D feature width, A=4 angle width, L=80 instruction length):
``view`` (D,), ``candidates`` (K, D), ``candidate_angles`` (K, A), ``move_mask`` (K+1,) int8,
``send_mask`` (2,) int8, ``instruction`` (L,) int64, ``instruction_mask`` (L,) int8, ``message`` (M,)
(the mean of the partners' messages received this step), ``message_from`` (N-1,) int8,
``budget_left`` (1,), ``step_fraction`` (1,); with ``include_panorama=True`` also ``panorama``
(36, D) and ``panorama_angles`` (36, A); ``obs_mode="indices"`` replaces the feature arrays by
int64 rows of ``env.feature_table``. No goal, path or distance is observed (``env.oracle`` is the
teacher). Rewards: metres of geodesic progress per step, +2 / -2 at STOP within / beyond 3 m.
Truncation after ``max_steps`` (20) moves.

Arguments (all keyword; unknown keys are a ConfigError): world flags ``world`` ("procedural" |
"r2r"), ``world_seed``, ``connectivity_dir``, ``r2r_dir``, ``features``, or ``world_obj``; and
every ``EnvConfig`` field: ``split``, ``num_agents``, ``budget``, ``max_steps``, ``max_candidates``,
``msg_dim``, ``message_source``, ``obs_mode``, ``include_panorama``, ``angle_feat_size``,
``instruction_len``, ``rewards``, ``illegal_move``, ``absorbing``, ``episode_order``,
``feature_dtype``, ``instruction_access`` ("all" | "leader" | "split" | "none": who observes the
instruction), ``finished_can_send``, ``partner_heading`` ("arrival" | "uniform": where agents
k >= 1 face at their start), ``talk_rounds`` (R >= 0 send-only rounds before the first move),
``addressing`` ("broadcast" | "direct": a ``to`` recipient mask in the action), ``vocab_size``
and ``message_tokens`` (V ids, T per message, with ``message_source="token"``);
``render_mode`` ("human" | "rgb_array" | "ansi"). See docs/environment.md.

Talk rounds (``talk_rounds=R``): each episode opens with R rounds in which agents may only send.
The observation gains ``talk_round`` (1,) int8, 1 in a talk round; there ``move_mask`` allows
only move K, which means "stay" (a no-op, not STOP), and any other move is a masked move. Sends
are charged to the budget and arrive with the usual one-step latency; ``max_steps``,
``infos[agent]["step"]`` and ``step_fraction`` count moves only.

Addressed messages (``addressing="direct"``): the action gains ``to``, MultiBinary(N) (own bit
ignored; all ones is a broadcast); a transmission reaches only its recipients and costs one unit
whatever they are; the observation gains ``messages`` (N-1, M), one inbox row per partner in
``message_from`` order, beside ``message`` (the mean of what reached the receiver).

Token messages (``message_source="token"``, V = ``vocab_size``, T = ``message_tokens``): the
action's ``message`` is T ids in [0, V), sent under the same send bit, budget and latency rules;
the observation replaces ``message`` (and ``messages``) by ``message_ids`` (N-1, T) int64, each
partner's ids unchanged where its message arrived this step, V where it did not.

Trainers (RLlib, TorchRL, BenchMARL, SuperSuit + SB3): ``coopvln_env.integrations`` and
docs/integrations.md.

Version History
---------------
- v0: first release. Observations, actions, rewards and termination as above.
  Any change to them bumps the version.
- v0, options ``instruction_access`` and ``finished_can_send`` added (docs/variants.md); their
  defaults keep v0's observations, actions, rewards and termination unchanged.
- v0, option ``partner_heading`` added (docs/variants.md); its default ``"arrival"`` keeps v0's
  start headings unchanged.
- v0, ``instruction_access="none"`` added (no agent observes the instruction: the control that
  measures what it is worth); the other values are unchanged.
- v0, options ``talk_rounds`` (send-only rounds before the first move, observation key
  ``talk_round``) and ``addressing`` (``"direct"``: action field ``to``, observation key
  ``messages``) added; their defaults (0, ``"broadcast"``) keep v0's observations, actions,
  rewards and termination unchanged.
- v0, ``message_source="token"`` (a discrete channel: action ``message`` MultiDiscrete, observation
  key ``message_ids``) and its options ``vocab_size``, ``message_tokens`` added; the default source
  (``"action"``) keeps v0's observations, actions, rewards and termination unchanged.
"""

from __future__ import annotations

from pettingzoo.utils.conversions import parallel_to_aec

from coopvln_env.pettingzoo_env import CoopVLNParallelEnv

raw_env = CoopVLNParallelEnv


def parallel_env(**options) -> CoopVLNParallelEnv:
    """The ParallelEnv; ``options`` are world flags and EnvConfig fields (see docs/environment.md)."""
    return CoopVLNParallelEnv(**options)


def env(**options):
    """The AEC form of the same environment (agents act in turn; PettingZoo's ``parallel_to_aec``)."""
    return parallel_to_aec(parallel_env(**options))
