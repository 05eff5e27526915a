"""A small word-level tokenizer fitted to the kit's instructions and reasoning texts, plus `<loc_i>` tokens.

Text is normalised (lower case, every run of whitespace -> one space, stripped) and split into pieces:
`<loc_i>` tokens, words, whole numbers and single punctuation marks. A piece remembers whether a space
preceded it (GPT-2 style: " cube" and "cube" are different pieces), so `decode(encode(t)) == normalize(t)`
exactly for text made of fitted pieces, with no rules about where spaces go.

Ids: 0-3 are <pad> <bos> <eos> <unk>; then the P x P loc tokens (`loc_id(i) = 4 + i`, independent of the
corpus, so the visual head's loc ids never move); then the pieces that are always present (a lone space,
digits and ASCII punctuation, with and without a leading space) and the fitted pieces, most frequent first.

Never crashes on unseen text: an unseen number is spelled digit by digit, an unseen " word" whose bare form
is known becomes " " + "word", anything else becomes <unk>.
"""
import hashlib
import json
import re
import string
from collections import Counter

import torch

from vlaos_core.atomic import atomic_write_text

SPECIALS = ("<pad>", "<bos>", "<eos>", "<unk>")
FORMAT = "vlaos-kit-tokenizer/1"
# One piece: an optional leading space, then a loc token, a word, a number, or one other character.
PIECE = re.compile(r" ?(?:<loc_\d+>|[a-z]+|\d+|[^\sa-z\d])")
ALWAYS = tuple(" " + c for c in string.digits + string.punctuation) + tuple(string.digits + string.punctuation)


def normalize(text: str) -> str:
    return " ".join(text.lower().split())


class Tokenizer:
    def __init__(self, pieces: list[str], loc_grid: int):
        if loc_grid < 1:
            raise ValueError(f"loc_grid must be a positive grid size P (P x P loc tokens), got {loc_grid}")
        self.loc_grid = loc_grid
        locs = [f"<loc_{i}>" for i in range(loc_grid * loc_grid)]
        self.id_to_piece = list(SPECIALS) + locs + [" "]
        self.id_to_piece += [p for p in dict.fromkeys(ALWAYS + tuple(pieces)) if p not in self.id_to_piece]
        self.piece_to_id = {p: i for i, p in enumerate(self.id_to_piece)}
        self.pad_id, self.bos_id, self.eos_id, self.unk_id = range(4)
        self.space_id = self.piece_to_id[" "]

    @classmethod
    def fit(cls, texts: list[str], loc_grid: int, min_count: int = 1) -> "Tokenizer":
        """Keep every piece seen at least `min_count` times, most frequent first (ties: first seen).

        Each kept piece brings its twin with/without the leading space, so a word seen only mid-sentence
        is still one token at the start of a text.
        """
        if isinstance(texts, str):
            raise TypeError("Tokenizer.fit expects a list of strings, got one str")
        counts = Counter(p for t in texts for p in PIECE.findall(normalize(t)) if not p.lstrip().startswith("<loc_"))
        kept = [p for p, c in counts.most_common() if c >= min_count]
        return cls([q for p in kept for q in (p, p[1:] if p.startswith(" ") else " " + p)], loc_grid)

    @property
    def vocab_size(self) -> int:
        return len(self.id_to_piece)

    def loc_id(self, i: int) -> int:
        if not 0 <= i < self.loc_grid ** 2:
            raise ValueError(f"loc index {i} is outside the {self.loc_grid}x{self.loc_grid} grid "
                             f"(expected 0..{self.loc_grid ** 2 - 1})")
        return len(SPECIALS) + i

    def _piece_ids(self, piece: str) -> list[int]:
        if piece in self.piece_to_id:
            return [self.piece_to_id[piece]]
        spaced, bare = piece.startswith(" "), piece.lstrip()
        if bare.isdigit():  # spell an unseen number digit by digit; digits are always in the vocabulary
            return [self.piece_to_id[(" " if spaced and j == 0 else "") + d] for j, d in enumerate(bare)]
        if spaced and bare in self.piece_to_id:
            return [self.space_id, self.piece_to_id[bare]]
        return ([self.space_id] if spaced else []) + [self.unk_id]

    def encode(self, text: str, bos: bool = True, eos: bool = True) -> list[int]:
        ids = [i for p in PIECE.findall(normalize(text)) for i in self._piece_ids(p)]
        return [self.bos_id] * bos + ids + [self.eos_id] * eos

    def decode(self, ids, skip_special: bool = True) -> str:
        if isinstance(ids, torch.Tensor):
            ids = ids.tolist()
        pieces = []
        for i in ids:
            if not 0 <= i < self.vocab_size:
                raise ValueError(f"token id {i} is outside the vocabulary (expected 0..{self.vocab_size - 1})")
            if skip_special and i in (self.pad_id, self.bos_id, self.eos_id):
                continue
            pieces.append(self.id_to_piece[i])
        return "".join(pieces)

    def encode_batch(self, texts: list[str], max_len: int | None = None, bos: bool = True, eos: bool = True):
        """-> (ids LongTensor [B, L], mask BoolTensor [B, L]), right padded with <pad>.

        L = max_len (longer texts are cut to their first max_len tokens) or, if None, the longest text.
        """
        if isinstance(texts, str):
            raise TypeError("encode_batch expects a list of strings, got one str")
        rows = [self.encode(t, bos, eos) for t in texts]
        length = max_len if max_len is not None else max((len(r) for r in rows), default=0)
        ids = torch.full((len(rows), length), self.pad_id, dtype=torch.long)
        mask = torch.zeros((len(rows), length), dtype=torch.bool)
        for b, row in enumerate(rows):
            row = row[:length]
            ids[b, :len(row)] = torch.tensor(row, dtype=torch.long)
            mask[b, :len(row)] = True
        return ids, mask

    def fingerprint(self) -> str:
        """Short hash of the vocabulary, for cache keys of models whose embedding rows follow it."""
        return hashlib.sha256("\n".join(self.id_to_piece).encode()).hexdigest()[:12]

    def to_dict(self) -> dict:
        first_fitted = len(SPECIALS) + self.loc_grid ** 2
        return {"format": FORMAT, "loc_grid": self.loc_grid, "pieces": self.id_to_piece[first_fitted:]}

    def save(self, path) -> None:
        atomic_write_text(path, json.dumps(self.to_dict(), ensure_ascii=False))

    @classmethod
    def from_dict(cls, data: dict, where: str = "tokenizer") -> "Tokenizer":
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            found = data.get("format") if isinstance(data, dict) else type(data).__name__
            raise ValueError(f"{where}: expected a tokenizer with format {FORMAT!r}, found {found!r}")
        for key, kind in (("loc_grid", int), ("pieces", list)):
            if not isinstance(data.get(key), kind):
                raise ValueError(f"{where}: key {key!r} missing or not a {kind.__name__}")
        tok = cls(data["pieces"], data["loc_grid"])
        if tok.to_dict()["pieces"] != data["pieces"]:
            raise ValueError(f"{where}: pieces are not in the order this tokenizer writes them (edited file?)")
        return tok

    @classmethod
    def load(cls, path) -> "Tokenizer":
        try:
            with open(path, encoding="utf-8") as f:
                data = json.load(f)
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not a tokenizer JSON file ({e})") from None
        return cls.from_dict(data, where=str(path))
