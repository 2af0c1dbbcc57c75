r"""R2R-compatible tokenizer and vocabulary (VLN-CONVENTIONS section 5).

Tokenisation is Anderson's / EnvDrop's ``Tokenizer.split_sentence``, reproduced exactly so that
vocabularies and token counts match the community's: split on the regex ``(\W+)``, strip and
lower-case every piece, drop empty pieces; a piece made only of punctuation is split into single
characters unless it is all dots (``".."`` stays one token). Pieces that mix punctuation and
inner whitespace (``". ."``) are not "punctuation only" under that rule and stay one token, as
in the original.

The vocabulary is ``<PAD>`` = 0, ``<UNK>`` = 1, ``<EOS>`` = 2, ``<BOS>`` = 3, then the training
words with count >= ``min_count`` in descending count (ties by first occurrence). Anderson's
``train_vocab.txt`` has only the first three specials; EnvDrop appends ``<BOS>`` at runtime as
the *last* id. Here ``<BOS>`` has the fixed id 3 so that special ids do not depend on the
vocabulary size. :meth:`Vocab.load` reads both file layouts; :meth:`Vocab.save` writes either.

Encoding is EnvDrop's: ``<BOS> w_1 ... w_k <EOS>`` padded with ``<PAD>`` to ``max_len`` (80);
on overflow the sequence is cut to ``max_len`` and its last slot becomes ``<EOS>``.
"""

from __future__ import annotations

import os
import re
import string
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Literal

import numpy as np

from coopvln_env.errors import ConfigError, DataError
from coopvln_env.io import atomic_write_text, read_text

__all__ = [
    "BOS",
    "BOS_ID",
    "EOS",
    "EOS_ID",
    "MAX_INSTRUCTION_LENGTH",
    "MIN_WORD_COUNT",
    "PAD",
    "PAD_ID",
    "SPECIAL_TOKENS",
    "UNK",
    "UNK_ID",
    "Vocab",
    "tokenize",
]

PAD, UNK, EOS, BOS = "<PAD>", "<UNK>", "<EOS>", "<BOS>"
PAD_ID, UNK_ID, EOS_ID, BOS_ID = 0, 1, 2, 3
SPECIAL_TOKENS: tuple[str, ...] = (PAD, UNK, EOS, BOS)
"""Special tokens in id order."""

ANDERSON_SPECIAL_TOKENS: tuple[str, ...] = (PAD, UNK, EOS)
"""The specials heading Anderson's ``train_vocab.txt`` (no ``<BOS>``)."""

MAX_INSTRUCTION_LENGTH = 80
"""EnvDrop's ``maxInput`` (Anderson's ``MAX_INPUT_LENGTH``): encoded length with BOS/EOS."""

MIN_WORD_COUNT = 5
"""Anderson's ``build_vocab(min_count=5)``."""

_SPLIT_REGEX = re.compile(r"(\W+)")
_PUNCTUATION = frozenset(string.punctuation)

VocabLayout = Literal["coopvln", "anderson"]


def tokenize(text: str) -> list[str]:
    """Split an instruction into R2R tokens (words and punctuation), exactly as Anderson/EnvDrop.

    Args:
        text: An instruction.

    Returns:
        Lower-cased tokens, without ``<BOS>``/``<EOS>``.

    Example:
        >>> tokenize("Walk past the sofa, then stop!?")
        ['walk', 'past', 'the', 'sofa', ',', 'then', 'stop', '!', '?']
        >>> tokenize("Go up the stairs... Wait by the door's left.")
        ['go', 'up', 'the', 'stairs', '...', 'wait', 'by', 'the', 'door', "'", 's', 'left', '.']
    """
    tokens: list[str] = []
    for piece in _SPLIT_REGEX.split(text.strip()):
        word = piece.strip().lower()
        if not word:
            continue
        # A piece starting with a letter or digit is not punctuation only: skip the scan (most pieces).
        if (
            word[0] in _PUNCTUATION
            and all(c in _PUNCTUATION for c in word)
            and not all(c == "." for c in word)
        ):
            tokens.extend(word)
        else:
            tokens.append(word)
    return tokens


def _check_max_len(max_len: int) -> None:
    if max_len < 2:
        raise ConfigError(f"max_len must be >= 2 (room for <BOS> and <EOS>), got {max_len}")


class Vocab:
    """Token <-> id mapping with the R2R special tokens, and the EnvDrop encoder.

    Build it from the training instructions with :meth:`build`, or read a shipped file with
    :meth:`load`. Instances are immutable in practice (no mutating methods), so they can be
    shared between environments.

    Args:
        words: The non-special tokens in id order (ids start at ``len(SPECIAL_TOKENS)``).

    Raises:
        DataError: A word repeats, is a special token, is empty, or contains a line break
            (it could not be saved one per line).
    """

    def __init__(self, words: Iterable[str]):
        self._tokens: tuple[str, ...] = SPECIAL_TOKENS + tuple(words)
        self._index: dict[str, int] = {}
        for i, token in enumerate(self._tokens):
            if not token or token != token.strip() or "\n" in token or "\r" in token:
                raise DataError(
                    f"vocabulary token {token!r} (id {i}) is empty or has outer/line-break whitespace"
                )
            if token in self._index:
                raise DataError(
                    f"vocabulary token {token!r} appears twice (ids {self._index[token]} and {i})"
                )
            self._index[token] = i

    # ---------------------------------------------------------------- construction

    @classmethod
    def build(cls, instructions: Iterable[str], min_count: int = MIN_WORD_COUNT) -> Vocab:
        """Build the vocabulary of a corpus, as Anderson's ``build_vocab``.

        Args:
            instructions: Instruction strings (the training split's only, to keep val unseen).
            min_count: Keep tokens occurring at least this many times.

        Returns:
            Specials, then the kept tokens by descending count, ties by first occurrence
            (Counter.most_common's order), so the same corpus always gives the same ids.
        """
        return cls.build_from_tokens((tokenize(text) for text in instructions), min_count)

    @classmethod
    def build_from_tokens(
        cls, token_lists: Iterable[Sequence[str]], min_count: int = MIN_WORD_COUNT
    ) -> Vocab:
        """:meth:`build` from instructions already split by :func:`tokenize` (tokenized once, shared
        with the episode tables)."""
        if min_count < 1:
            raise ConfigError(f"min_count must be >= 1, got {min_count}")
        counts: dict[str, int] = {}  # insertion order = first occurrence
        for tokens in token_lists:
            for token in tokens:
                counts[token] = counts.get(token, 0) + 1
        ranked = sorted(counts.items(), key=lambda kv: -kv[1])  # stable: ties keep first occurrence
        specials = set(SPECIAL_TOKENS)
        return cls(w for w, n in ranked if n >= min_count and w not in specials)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Vocab:
        """Read a vocabulary file, one token per line.

        Both layouts are accepted: this package's (``<PAD> <UNK> <EOS> <BOS>`` first) and
        Anderson's ``train_vocab.txt`` (``<PAD> <UNK> <EOS>`` first, no ``<BOS>``; ``<BOS>`` then
        gets id 3 and the words shift by one relative to EnvDrop's ids).

        Raises:
            DataError: Missing file, wrong specials, a blank, padded or duplicate line; names the
                file and the line number.
        """
        path = Path(path)
        lines = read_text(path, "vocabulary file").split("\n")
        if lines and lines[-1] == "":
            lines.pop()  # the final newline
        seen: dict[str, int] = {}
        for lineno, line in enumerate(lines, start=1):
            if line.endswith("\r"):
                line = line[:-1]
                lines[lineno - 1] = line
            if not line.strip():
                raise DataError("blank line in vocabulary file", path=path, item=f"line {lineno}")
            if line != line.strip():
                raise DataError(
                    f"token {line!r} has leading/trailing whitespace", path=path, item=f"line {lineno}"
                )
            if line in seen:
                raise DataError(
                    f"duplicate token {line!r} (first on line {seen[line]})", path=path, item=f"line {lineno}"
                )
            seen[line] = lineno
        head = tuple(lines[: len(ANDERSON_SPECIAL_TOKENS)])
        if head != ANDERSON_SPECIAL_TOKENS:
            raise DataError(
                f"a vocabulary must start with {', '.join(ANDERSON_SPECIAL_TOKENS)}; got {list(head)}",
                path=path,
                item="line 1",
            )
        words = lines[len(ANDERSON_SPECIAL_TOKENS) :]
        if words and words[0] == BOS:
            words = words[1:]
        elif BOS in seen:
            raise DataError(f"{BOS} must be on line 4 or absent", path=path, item=f"line {seen[BOS]}")
        return cls(words)

    def save(self, path: str | os.PathLike[str], *, layout: VocabLayout = "coopvln") -> Path:
        """Write one token per line, atomically (temp file + os.replace).

        Args:
            path: Destination file; its directory must exist.
            layout: ``"coopvln"`` writes all four specials; ``"anderson"`` omits ``<BOS>`` and so
                is a drop-in ``train_vocab.txt`` for Anderson/EnvDrop code.

        Returns:
            The path written.
        """
        if layout == "coopvln":
            tokens = self._tokens
        elif layout == "anderson":
            tokens = ANDERSON_SPECIAL_TOKENS + self.words
        else:
            raise ConfigError(f"layout must be 'coopvln' or 'anderson', got {layout!r}")
        path = Path(path)
        atomic_write_text(path, "".join(t + "\n" for t in tokens))
        return path

    # ---------------------------------------------------------------- lookup

    @property
    def tokens(self) -> tuple[str, ...]:
        """All tokens in id order, specials first."""
        return self._tokens

    @property
    def words(self) -> tuple[str, ...]:
        """The non-special tokens in id order."""
        return self._tokens[len(SPECIAL_TOKENS) :]

    def __len__(self) -> int:
        return len(self._tokens)

    def __contains__(self, token: object) -> bool:
        return token in self._index

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Vocab) and self._tokens == other._tokens

    def __hash__(self) -> int:
        return hash(self._tokens)

    def __repr__(self) -> str:
        return f"Vocab({len(self)} tokens: {len(SPECIAL_TOKENS)} specials + {len(self.words)} words)"

    def token_id(self, token: str) -> int:
        """Id of ``token``, ``<UNK>`` when it is not in the vocabulary."""
        return self._index.get(token, UNK_ID)

    # ---------------------------------------------------------------- encoding

    def encode(self, text: str, max_len: int = MAX_INSTRUCTION_LENGTH) -> tuple[np.ndarray, np.ndarray]:
        """Encode an instruction in EnvDrop form ``<BOS> w... <EOS>``, padded with ``<PAD>``.

        Args:
            text: The instruction.
            max_len: Output length L (>= 2). Longer instructions are cut and end with ``<EOS>``
                at position ``max_len - 1``. An empty instruction encodes as ``<BOS> <EOS>``
                (EnvDrop returns None there, which an env cannot use).

        Returns:
            ``(ids, mask)``: ids int64 (max_len,), mask int8 (max_len,) with 1 on real tokens
            (BOS, words, EOS) and 0 on padding.

        Example:
            >>> v = Vocab(["walk", "left"])
            >>> ids, mask = v.encode("Walk left now", max_len=8)
            >>> ids.tolist(), mask.tolist()
            ([3, 4, 5, 1, 2, 0, 0, 0], [1, 1, 1, 1, 1, 0, 0, 0])
        """
        _check_max_len(max_len)
        ids = np.zeros(max_len, dtype=np.int64)
        mask = np.zeros(max_len, dtype=np.int8)
        self._encode_tokens_into(tokenize(text), ids, mask)
        return ids, mask

    def encode_batch(
        self, texts: Sequence[str], max_len: int = MAX_INSTRUCTION_LENGTH
    ) -> tuple[np.ndarray, np.ndarray]:
        """Encode many instructions into preallocated ``(n, max_len)`` int64 ids / int8 masks.

        Row k equals ``encode(texts[k], max_len)``.
        """
        return self.encode_tokens_batch([tokenize(text) for text in texts], max_len)

    def encode_tokens_batch(
        self, token_lists: Sequence[Sequence[str]], max_len: int = MAX_INSTRUCTION_LENGTH
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`encode_batch` of instructions already split by :func:`tokenize`."""
        _check_max_len(max_len)
        n = len(token_lists)
        ids = np.zeros((n, max_len), dtype=np.int64)
        mask = np.zeros((n, max_len), dtype=np.int8)
        for k, tokens in enumerate(token_lists):
            self._encode_tokens_into(tokens, ids[k], mask[k])
        return ids, mask

    def _encode_tokens_into(self, tokens: Sequence[str], ids: np.ndarray, mask: np.ndarray) -> None:
        max_len = ids.shape[0]
        get = self._index.get
        words = [get(t, UNK_ID) for t in tokens][: max_len - 2]
        n = len(words) + 2
        ids[0] = BOS_ID
        ids[1 : n - 1] = words
        ids[n - 1] = EOS_ID
        mask[:n] = 1

    def decode(self, ids: Iterable[int]) -> str:
        """Turn ids back into space-joined tokens, for logs and debugging.

        ``<BOS>`` is skipped and decoding stops at the first ``<EOS>`` or ``<PAD>``; unknown
        words come back as ``<UNK>``.

        Raises:
            DataError: An id outside ``[0, len(self))``.
        """
        out: list[str] = []
        for raw in ids:
            i = int(raw)
            if not 0 <= i < len(self._tokens):
                raise DataError(f"token id {i} is outside the vocabulary [0, {len(self._tokens)})")
            if i in (EOS_ID, PAD_ID):
                break
            if i != BOS_ID:
                out.append(self._tokens[i])
        return " ".join(out)
