"""Who observes which instruction tokens: the ``instruction_access`` variants of the core.

``"all"`` (the paper) needs nothing here: every agent observes its episode's tokens. The
other variants build one token row per (episode, agent), so that the observation is a single
gather whatever the variant, and nothing an agent may not know is ever stored in its row:

* ``"leader"``: agent_0's row is the instruction, every other row is all ``<PAD>`` (id 0) with
  a zero mask;
* ``"split"``: agent k's row encodes only its share of the sentences (see :func:`split_text`);
* ``"none"``: every row is all ``<PAD>`` with a zero mask (the instruction-free control).
"""

from __future__ import annotations

import re

import numpy as np

from coopvln_env.errors import ConfigError

_SENTENCE_END = re.compile(r"(?<=[.!?])\s+")


def split_text(text: str, num_agents: int) -> list[str]:
    """Agent k's share of an instruction: contiguous sentence groups, in path order.

    Sentence s of S goes to agent ``floor(s * N / S)``, so agent 0 (the start of the path) gets
    the first sentences and agent N-1 (the end, where all stop) the last. The generated and R2R
    instructions describe the path in order but carry no sentence-to-viewpoint alignment, so the
    split is by count. With fewer sentences than agents the words are split the same way
    instead, so that no agent is left with nothing.
    """
    sentences = [s for s in _SENTENCE_END.split(text.strip()) if s]
    units, sep = (sentences, " ") if len(sentences) >= num_agents else (text.split(), " ")
    s = len(units)
    parts: list[list[str]] = [[] for _ in range(num_agents)]
    for i, unit in enumerate(units):
        parts[min(num_agents - 1, i * num_agents // max(s, 1))].append(unit)
    return [sep.join(p) for p in parts]


def agent_instruction_rows(
    vocab, texts: list[str], tokens: np.ndarray, mask: np.ndarray, num_agents: int, access: str
) -> tuple[np.ndarray, np.ndarray] | None:
    """(P*N, L) tokens and mask, row ``p*N + k`` for agent k of episode p; None for ``"all"``.

    Args:
        vocab: the world's vocabulary (``encode_batch``), for the ``"split"`` parts.
        texts: the P instructions, in the order of ``tokens``.
        tokens, mask: (P, L) the full instructions as every agent observes them under ``"all"``.
        num_agents: N.
        access: an ``EnvConfig.instruction_access`` value.
    """
    if access == "all":
        return None
    p, length = tokens.shape
    if access in ("leader", "none"):
        out_t = np.zeros((p, num_agents, length), dtype=np.int64)
        out_m = np.zeros((p, num_agents, length), dtype=np.int8)
        if access == "leader":
            out_t[:, 0], out_m[:, 0] = tokens, mask
    elif access == "split":
        parts = [part for text in texts for part in split_text(text, num_agents)]
        enc_t, enc_m = vocab.encode_batch(parts, max_len=length)
        out_t = np.asarray(enc_t, dtype=np.int64).reshape(p, num_agents, length)
        out_m = np.asarray(enc_m, dtype=np.int8).reshape(p, num_agents, length)
    else:
        raise ConfigError(f"instruction_access={access!r}: must be 'all', 'leader', 'split' or 'none'")
    rows_t = np.ascontiguousarray(out_t.reshape(p * num_agents, length))
    rows_m = np.ascontiguousarray(out_m.reshape(p * num_agents, length))
    rows_t.flags.writeable = False
    rows_m.flags.writeable = False
    return rows_t, rows_m
