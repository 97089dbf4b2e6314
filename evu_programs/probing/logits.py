"""Yes/no readings from first-token log-probabilities, and the belief arithmetic on them.

A reading folds every variant of "yes" (and of "no") among the top-k first tokens into one
log-probability: case and surrounding whitespace (and the SentencePiece/BPE space markers
some providers leave in) do not matter, so "Yes", " yes" and "YES" count together (their
probabilities add). A word absent from the top-k gets the lowest top-k log-probability (the
floor: its true value is at most that) and is flagged.

raw belief s = l_yes - l_no; question bias b = s on an empty history (goal only);
debiased belief beta = s - b; true belief value A = y * beta with y = +1 when the true answer
is yes and -1 when it is no. A > 0: the belief agrees with the world."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

from pydantic import BaseModel

__all__ = ["Reading", "read_top_logprobs", "top_logprobs_of", "belief_value"]

_MARKERS = "\u2581\u0120"  # SentencePiece '▁' and byte-level BPE 'Ġ' space markers


def _word(token: str) -> str:
    return token.strip().strip(_MARKERS).strip().lower()


def _logsumexp(values: list[float]) -> float:
    top = max(values)
    return top + math.log(sum(math.exp(v - top) for v in values))


class Reading(BaseModel):
    """The folded first-token log-probabilities of 'yes' and 'no'."""

    l_yes: float
    l_no: float
    yes_missing: bool = False
    no_missing: bool = False
    top_k: int = 0

    @property
    def s(self) -> float:
        """Raw belief: l_yes - l_no."""
        return self.l_yes - self.l_no

    @property
    def flagged(self) -> bool:
        """A word was not among the top-k and got the floor."""
        return self.yes_missing or self.no_missing


def read_top_logprobs(top: Iterable[tuple[str, float]]) -> Reading:
    """Fold (token, logprob) pairs of the first position into a `Reading`."""
    pairs = [(str(tok), float(lp)) for tok, lp in top]
    if not pairs:
        raise ValueError("no top logprobs to read")
    floor = min(lp for _, lp in pairs)
    found: dict[str, list[float]] = {"yes": [], "no": []}
    for token, lp in pairs:
        word = _word(token)
        if word in found:
            found[word].append(lp)
    l_yes = _logsumexp(found["yes"]) if found["yes"] else floor
    l_no = _logsumexp(found["no"]) if found["no"] else floor
    return Reading(
        l_yes=l_yes, l_no=l_no, yes_missing=not found["yes"], no_missing=not found["no"], top_k=len(pairs)
    )


def _get(obj: Any, key: str) -> Any:
    return obj.get(key) if isinstance(obj, Mapping) else getattr(obj, key, None)


def top_logprobs_of(logprobs: Any) -> list[tuple[str, float]] | None:
    """The first position's top (token, logprob) pairs from an OpenAI-style `logprobs` object
    (`{"content": [{"token", "logprob", "top_logprobs": [...]}]}`); None when absent."""
    content = _get(logprobs, "content") if logprobs is not None else None
    if not content:
        return None
    first = content[0]
    top = _get(first, "top_logprobs") or []
    pairs = [(_get(t, "token"), _get(t, "logprob")) for t in top]
    pairs = [(t, lp) for t, lp in pairs if t is not None and lp is not None]
    if not pairs and _get(first, "token") is not None:  # top_logprobs not served: the chosen token only
        pairs = [(_get(first, "token"), _get(first, "logprob"))]
    return pairs or None


def belief_value(reading: Reading, bias: Reading, answer: bool) -> tuple[float, float]:
    """(beta, A): the debiased belief s - b and the true belief value y * beta."""
    beta = reading.s - bias.s
    return beta, (1.0 if answer else -1.0) * beta
