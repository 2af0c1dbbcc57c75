"""Tests of the R2R tokenizer and vocabulary (VLN-CONVENTIONS sections 5 and 6)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from coopvln_env.data.tokenizer import (
    BOS_ID,
    EOS_ID,
    MAX_INSTRUCTION_LENGTH,
    PAD_ID,
    SPECIAL_TOKENS,
    UNK_ID,
    Vocab,
    tokenize,
)
from coopvln_env.errors import ConfigError, DataError


@pytest.mark.parametrize(
    ("text", "tokens"),
    [
        ("Walk past the sofa, then stop.", ["walk", "past", "the", "sofa", ",", "then", "stop", "."]),
        ("  TURN Left  ", ["turn", "left"]),
        ("Stop!? Now", ["stop", "!", "?", "now"]),  # punctuation-only pieces split into characters
        ("wait...", ["wait", "..."]),  # ... unless all dots
        ("up the stairs.. then", ["up", "the", "stairs", "..", "then"]),
        ("the door's handle", ["the", "door", "'", "s", "handle"]),
        ('the "blue" room', ["the", '"', "blue", '"', "room"]),
        ("go right.), then", ["go", "right", ".", ")", ",", "then"]),
        ("stop. . then", ["stop", ". .", "then"]),  # inner space: not punctuation-only, one token
        ("2nd floor_lobby", ["2nd", "floor_lobby"]),  # \w includes digits and underscore
        ("", []),
        ("   ", []),
    ],
)
def test_tokenize(text: str, tokens: list[str]) -> None:
    assert tokenize(text) == tokens


def test_special_ids() -> None:
    assert SPECIAL_TOKENS == ("<PAD>", "<UNK>", "<EOS>", "<BOS>")
    assert (PAD_ID, UNK_ID, EOS_ID, BOS_ID) == (0, 1, 2, 3)
    v = Vocab(["a"])
    assert [v.token_id(t) for t in SPECIAL_TOKENS] == [0, 1, 2, 3]
    assert v.token_id("a") == 4 and v.token_id("zzz") == UNK_ID
    assert len(v) == 5 and "a" in v and "zzz" not in v


CORPUS = [
    "Walk left. Walk right.",
    "Turn left, walk to the door.",
    "Walk to the door, stop.",
    "Stop at the door.",
]


def test_build_orders_by_count_then_first_occurrence() -> None:
    v = Vocab.build(CORPUS, min_count=2)
    # counts: . 5, walk 4, the 3, door 3, left 2, "," 2, to 2, stop 2, turn/right/at 1;
    # ties keep the order of first occurrence
    assert v.words == (".", "walk", "the", "door", "left", ",", "to", "stop")
    assert Vocab.build(CORPUS, min_count=4).words == (".", "walk")
    assert Vocab.build(CORPUS, min_count=100).words == ()
    with pytest.raises(ValueError, match="min_count"):
        Vocab.build(CORPUS, min_count=0)


def test_encode_envdrop_form() -> None:
    v = Vocab.build(CORPUS, min_count=2)
    ids, mask = v.encode("Walk to the kitchen.", max_len=10)
    assert ids.dtype == np.int64 and mask.dtype == np.int8
    assert ids.shape == mask.shape == (10,)
    w = v.token_id
    assert ids.tolist() == [BOS_ID, w("walk"), w("to"), w("the"), UNK_ID, w("."), EOS_ID, 0, 0, 0]
    assert mask.tolist() == [1] * 7 + [0] * 3
    assert v.decode(ids) == "walk to the <UNK> ."
    assert v.encode("walk")[0].shape == (MAX_INSTRUCTION_LENGTH,)
    empty, empty_mask = v.encode("", max_len=4)
    assert empty.tolist() == [BOS_ID, EOS_ID, 0, 0] and empty_mask.tolist() == [1, 1, 0, 0]


def test_encode_overflow_puts_eos_last() -> None:
    v = Vocab(["w"])
    exact, exact_mask = v.encode(" ".join(["w"] * 6), max_len=8)  # BOS + 6 + EOS = 8: fits
    assert exact.tolist() == [BOS_ID] + [4] * 6 + [EOS_ID] and exact_mask.all()
    over, over_mask = v.encode(" ".join(["w"] * 20), max_len=8)
    assert over.tolist() == [BOS_ID] + [4] * 6 + [EOS_ID]
    assert over_mask.all()
    assert v.decode(over) == " ".join(["w"] * 6)
    with pytest.raises(ValueError, match="max_len"):
        v.encode("w", max_len=1)


def test_encode_batch_matches_encode() -> None:
    v = Vocab.build(CORPUS, min_count=2)
    texts = CORPUS + ["", "walk " * 50]
    ids, mask = v.encode_batch(texts, max_len=12)
    assert ids.shape == mask.shape == (len(texts), 12)
    assert ids.dtype == np.int64 and mask.dtype == np.int8
    for k, text in enumerate(texts):
        one_ids, one_mask = v.encode(text, max_len=12)
        np.testing.assert_array_equal(ids[k], one_ids)
        np.testing.assert_array_equal(mask[k], one_mask)
    assert v.encode_batch([], max_len=12)[0].shape == (0, 12)


def test_decode_rejects_bad_ids() -> None:
    v = Vocab(["a"])
    assert v.decode([BOS_ID, 4, UNK_ID, EOS_ID, 4]) == "a <UNK>"
    with pytest.raises(ValueError, match="outside"):
        v.decode([5])


def test_vocab_constructor_rejects_bad_words() -> None:
    with pytest.raises(ValueError, match="twice"):
        Vocab(["a", "a"])
    with pytest.raises(ValueError, match="twice"):
        Vocab(["<UNK>"])
    with pytest.raises(ValueError, match="empty"):
        Vocab([""])
    with pytest.raises(ValueError, match="line-break"):
        Vocab(["a\nb"])


def test_save_load_round_trip_both_layouts(tmp_path: Path) -> None:
    v = Vocab.build(CORPUS, min_count=2)
    ours = v.save(tmp_path / "vocab.txt")
    lines = ours.read_text().splitlines()
    assert lines[:4] == list(SPECIAL_TOKENS) and len(lines) == len(v)
    assert Vocab.load(ours) == v
    anderson = v.save(tmp_path / "train_vocab.txt", layout="anderson")
    assert anderson.read_text().splitlines() == ["<PAD>", "<UNK>", "<EOS>", *v.words]
    assert Vocab.load(anderson) == v  # <BOS> gets id 3 on load
    crlf = tmp_path / "crlf.txt"
    crlf.write_bytes(ours.read_bytes().replace(b"\n", b"\r\n"))
    assert Vocab.load(crlf) == v
    assert sorted(p.name for p in tmp_path.iterdir()) == ["crlf.txt", "train_vocab.txt", "vocab.txt"]
    with pytest.raises(ValueError, match="layout"):
        v.save(tmp_path / "x.txt", layout="json")  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("content", "match", "line"),
    [
        ("<PAD>\n<UNK>\n<EOS>\n<BOS>\nwalk\n\nleft\n", "blank line", 6),
        ("<PAD>\n<UNK>\n<EOS>\nwalk\nleft\nwalk\n", "duplicate token 'walk' \\(first on line 4\\)", 6),
        ("<PAD>\n<UNK>\n<EOS>\nwalk \n", "whitespace", 4),
        ("<UNK>\n<PAD>\n<EOS>\nwalk\n", "must start with", 1),
        ("<PAD>\n<UNK>\n<EOS>\nwalk\n<BOS>\n", "line 4 or absent", 5),
        ("", "must start with", 1),
    ],
    ids=["blank", "duplicate", "padded", "specials", "bos-late", "empty"],
)
def test_load_errors_name_file_and_line(tmp_path: Path, content: str, match: str, line: int) -> None:
    path = tmp_path / "bad_vocab.txt"
    path.write_text(content)
    with pytest.raises(DataError, match=match) as err:
        Vocab.load(path)
    assert err.value.path == path and err.value.item == f"line {line}"
    assert "bad_vocab.txt" in str(err.value) and f"line {line}" in str(err.value)


def test_load_missing_file(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="not found"):
        Vocab.load(tmp_path / "absent.txt")


# --------------------------------------------------------------------------------------------
# Real R2R
# --------------------------------------------------------------------------------------------


def _instructions(r2r_dir: Path, split: str) -> list[str]:
    with (r2r_dir / f"R2R_{split}.json").open() as f:
        return [text for item in json.load(f) for text in item["instructions"]]


@pytest.fixture(scope="module")
def train_instructions(r2r_dir: Path) -> list[str]:
    return _instructions(r2r_dir, "train")


@pytest.mark.realdata
def test_vocab_from_real_train_split(train_instructions: list[str], tmp_path: Path) -> None:
    assert len(train_instructions) == 14039
    v = Vocab.build(train_instructions)
    # Section 5: Anderson's train_vocab.txt = <PAD>,<UNK>,<EOS> + 988 words = 991 lines; rebuilding
    # from the local train json gives 990 lines, i.e. 987 words ("tot" no longer reaches 5).
    assert len(v.words) == 987
    assert len(v) == 4 + 987  # our layout adds <BOS> at id 3
    assert "tot" not in v
    assert v.words[:6] == ("the", ".", "and", "walk", "turn", "left")
    anderson = v.save(tmp_path / "train_vocab.txt", layout="anderson")
    assert len(anderson.read_text().splitlines()) == 990
    # deterministic: a rebuild writes byte-identical files
    first = v.save(tmp_path / "a.txt").read_bytes()
    second = Vocab.build(list(train_instructions)).save(tmp_path / "b.txt").read_bytes()
    assert first == second
    assert Vocab.load(tmp_path / "a.txt") == v
    # every kept word occurs at least 5 times, in non-increasing count order
    counts: dict[str, int] = {}
    for text in train_instructions:
        for token in tokenize(text):
            counts[token] = counts.get(token, 0) + 1
    kept = [counts[w] for w in v.words]
    assert min(kept) >= 5 and kept == sorted(kept, reverse=True)
    assert sum(n >= 5 for n in counts.values()) == 987


@pytest.mark.realdata
@pytest.mark.parametrize(
    ("split", "mean", "median", "p95", "longest", "shortest"),
    [
        ("train", 29.4, 28, 52, 156, 3),
        ("val_seen", 29.7, 28, 53, 96, 5),
        # section 6 says 29.3; the local file gives 29.249 (rounds to 29.2), hence the 0.06 tolerance
        ("val_unseen", 29.3, 27, 51, 133, 6),
    ],
)
def test_token_length_statistics(
    r2r_dir: Path, split: str, mean: float, median: int, p95: int, longest: int, shortest: int
) -> None:
    lengths = np.array([len(tokenize(t)) for t in _instructions(r2r_dir, split)])
    assert lengths.mean() == pytest.approx(mean, abs=0.06)
    assert np.median(lengths) == median
    assert np.percentile(lengths, 95) == pytest.approx(p95, abs=0.5)
    assert lengths.max() == longest and lengths.min() == shortest
    if split == "train":
        # with <EOS> (Anderson's count), 0.6% of train instructions exceed 80 tokens
        assert np.mean(lengths + 1 > 80) == pytest.approx(0.006, abs=0.0005)


@pytest.mark.realdata
def test_real_instructions_encode(train_instructions: list[str]) -> None:
    v = Vocab.build(train_instructions)
    ids, mask = v.encode_batch(train_instructions[:500])
    assert ids.shape == (500, 80)
    assert (ids[:, 0] == BOS_ID).all()
    lengths = mask.sum(axis=1)
    assert (ids[np.arange(500), lengths - 1] == EOS_ID).all()
    assert (ids[mask == 0] == PAD_ID).all()
    assert np.mean(ids[mask == 1] == UNK_ID) < 0.01  # the train vocabulary covers train text


def test_load_a_directory_names_it(tmp_path: Path) -> None:
    folder = tmp_path / "vocab.txt"
    folder.mkdir()
    with pytest.raises(DataError, match="vocabulary file is a directory") as err:
        Vocab.load(folder)
    assert err.value.path == folder


def test_argument_errors_are_package_errors() -> None:
    v = Vocab(["walk"])
    with pytest.raises(ConfigError, match="max_len"):
        v.encode("walk", max_len=-1)
    with pytest.raises(ConfigError, match="max_len"):
        v.encode_batch(["walk"], max_len=1)
    with pytest.raises(DataError, match="outside"):
        v.decode([99])
