"""Prompts as words: the testbed's text-to-motion setting (content and style of a take, in words).

A prompt is the take's content and style label, words split at '-' and joined as
``"walk turn left, elderly"``; its words are lower-case runs of letters. ``vocabulary`` lists the
distinct words of a set of prompts (sorted); ``tokenize`` turns prompts into word ids
``[P, max_words]`` (1-based ids into the vocabulary, 0 = padding). The denoiser's text encoder
(``model.TextEncoder``) and the evaluator's (``t2m.TextEncoder``) both read these ids.
"""

import re
from typing import Sequence, Tuple

import torch

MAX_WORDS = 8  # the longest prompt of dataset 2 has 5 ("raise up both hands, elderly")


def prompt(content: str, style: str) -> str:
    """'walk-turn-left', 'elderly' -> 'walk turn left, elderly'."""
    return "%s, %s" % (content.replace("-", " "), style.replace("-", " "))


def words(text: str) -> Tuple[str, ...]:
    """The lower-case words (runs of letters) of text."""
    return tuple(re.findall(r"[a-z]+", text.lower()))


def vocabulary(prompts: Sequence[str]) -> Tuple[str, ...]:
    """The distinct words of prompts, sorted."""
    return tuple(sorted({w for p in prompts for w in words(p)}))


def tokenize(
    prompts: Sequence[str], vocab: Sequence[str], max_words: int = MAX_WORDS
) -> torch.Tensor:
    """Word ids long [P, max_words] (vocabulary index + 1, 0 = padding); ValueError naming an unknown
    word, an empty prompt or one longer than max_words."""
    index = {w: i + 1 for i, w in enumerate(vocab)}
    out = torch.zeros(len(prompts), max_words, dtype=torch.long)
    for i, p in enumerate(prompts):
        ws = words(p)
        if not ws or len(ws) > max_words:
            raise ValueError(
                "prompt %r has %d words, need 1 to %d" % (p, len(ws), max_words)
            )
        unknown = [w for w in ws if w not in index]
        if unknown:
            raise ValueError(
                "prompt %r has word(s) %s outside the vocabulary %s"
                % (p, unknown, list(vocab))
            )
        out[i, : len(ws)] = torch.tensor([index[w] for w in ws])
    return out
