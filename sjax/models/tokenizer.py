"""Instruction tokenizer with no download: lower-cased words hashed into a fixed vocabulary.

Ids: 0 = pad, 1 = BOS (always first, so every sequence has a valid key), 2 = unknown (a word with
no ASCII letter or digit), 3.. = crc32(word) mod (vocab_size - 3) + 3. crc32 is stable across
processes and platforms (Python's hash() is salted), so the same instruction always gives the same
ids. Collisions are possible and harmless at these vocabulary sizes for a task-suite's few words.
"""

from __future__ import annotations

import re
import zlib
from typing import Sequence

import numpy as np

PAD, BOS, UNK = 0, 1, 2
_WORD = re.compile(r"[a-z0-9]+|[^\sa-z0-9]+")


class Tokenizer:
  """Tokenizer(vocab_size, max_len).encode(list[str]) -> np.int32 (B, max_len), right-padded."""

  def __init__(self, vocab_size: int, max_len: int):
    if vocab_size < 4 or max_len < 2:
      raise ValueError(f"Tokenizer needs vocab_size >= 4 and max_len >= 2, got {vocab_size}, {max_len}")
    self.vocab_size, self.max_len = vocab_size, max_len

  def word_id(self, word: str) -> int:
    if not re.search(r"[a-z0-9]", word):
      return UNK
    return zlib.crc32(word.encode("utf-8")) % (self.vocab_size - 3) + 3

  def encode(self, texts: Sequence[str]) -> np.ndarray:
    """Texts (B strings) -> int32 (B, max_len); longer instructions are truncated."""
    if isinstance(texts, str):
      raise ValueError("Tokenizer.encode takes a list of strings, got one str")
    out = np.zeros((len(texts), self.max_len), np.int32)
    for i, text in enumerate(texts):
      ids = [BOS] + [self.word_id(w) for w in _WORD.findall(text.lower())]
      ids = ids[:self.max_len]
      out[i, :len(ids)] = ids
    return out
