"""Money: a price table per model and the cost of token usage (``docs/evaluation.md``, "Cost").

Prices are US dollars per million tokens: input, cached input (the part of the input the
server served from its prompt cache) and output. The defaults are OpenAI's list prices as this
package records them (``PRICES_DATE``); pass your own table for other models, providers or
dates. A model not in the table has no cost (None), never a guessed one.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from .._checks import non_negative
from ..errors import InvalidInputError
from ..protocols import Usage

__all__ = ["PRICES", "PRICES_DATE", "Price", "cost_usd", "own_prices", "price_for", "table_of"]


@dataclass(frozen=True, slots=True)
class Price:
    """US dollars per million tokens."""

    input_per_m: float
    cached_input_per_m: float
    output_per_m: float

    def __post_init__(self) -> None:
        for name in ("input_per_m", "cached_input_per_m", "output_per_m"):
            object.__setattr__(
                self, name, non_negative(f"Price.{name}", getattr(self, name), "USD")
            )


PRICES_DATE = "2025-06"
"""When the default prices were copied from OpenAI's pricing page (standard tier)."""

PRICES: Mapping[str, Price] = {
    "gpt-4o": Price(2.50, 1.25, 10.00),
    "gpt-4o-2024-08-06": Price(2.50, 1.25, 10.00),
    "gpt-4o-2024-11-20": Price(2.50, 1.25, 10.00),
    "gpt-4o-mini": Price(0.15, 0.075, 0.60),
    "gpt-4.1": Price(2.00, 0.50, 8.00),
    "gpt-4.1-mini": Price(0.40, 0.10, 1.60),
}
"""The default price table, by model name as the server reports it."""


def price_for(model: str | None, prices: Mapping[str, Price] | None = None) -> Price | None:
    """The price of ``model``: an exact name, else the longest table name it starts with
    (``gpt-4o-2024-05-13`` -> ``gpt-4o``); None when the table has none."""
    table = PRICES if prices is None else prices
    if not model:
        return None
    if model in table:
        return table[model]
    matches = [name for name in table if model.startswith(name)]
    return table[max(matches, key=len)] if matches else None


def cost_usd(
    usage: Usage | None, model: str | None, prices: Mapping[str, Price] | None = None
) -> float | None:
    """Dollars for ``usage`` at ``model``'s price; None without usage or price.

    Cached input tokens are billed at the cached price, the rest of the input at the input
    price, output at the output price.

    Raises:
        InvalidInputError: a usage whose cached tokens exceed its prompt tokens.
    """
    price = price_for(model, prices)
    if usage is None or price is None:
        return None
    if usage.cached_tokens > usage.prompt_tokens:
        raise InvalidInputError(
            f"usage: {usage.cached_tokens} cached tokens of {usage.prompt_tokens} prompt tokens"
        )
    fresh = usage.prompt_tokens - usage.cached_tokens
    dollars = (
        fresh * price.input_per_m
        + usage.cached_tokens * price.cached_input_per_m
        + usage.completion_tokens * price.output_per_m
    ) / 1e6
    return dollars if math.isfinite(dollars) else None


def own_prices(table: Mapping[str, Price]) -> dict[str, dict[str, float]]:
    """The entries of ``table`` that are not the package's (``--price-in/--price-out``,
    ``--price-file``), JSON-ready for a run's settings (a replay prices its rows the same)."""
    return {
        name: {"input": p.input_per_m, "cached_input": p.cached_input_per_m,
               "output": p.output_per_m}
        for name, p in sorted(table.items()) if PRICES.get(name) != p
    }  # fmt: skip


def table_of(own: object) -> dict[str, Price]:
    """The price table a run recorded (:func:`own_prices`) on top of the package's.

    Raises:
        InvalidInputError: not ``{model: {input, cached_input, output}}`` in USD per million
            tokens (a results file is read as untrusted).
    """
    table = dict(PRICES)
    if own is None:
        return table
    if not isinstance(own, dict):
        raise InvalidInputError(f"prices: expected {{model: {{input, cached_input, output}}}}, "
                                f"got {type(own).__name__}")  # fmt: skip
    for name, p in own.items():
        fields = ("input", "cached_input", "output")
        if not isinstance(p, dict) or set(p) != set(fields):
            raise InvalidInputError(
                f"prices: {str(name)[:80]!r}: expected {{input, cached_input, output}}"
            )
        values = [p[f] for f in fields]
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            raise InvalidInputError(f"prices: {str(name)[:80]!r}: expected numbers (USD per 1M)")
        table[str(name)] = Price(*(float(v) for v in values))
    return table
