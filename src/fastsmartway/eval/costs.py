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

__all__ = ["PRICES", "PRICES_DATE", "Price", "cost_usd", "price_for"]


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
