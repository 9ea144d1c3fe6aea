"""The one JSON object of a reply: found in prose or a fence, decoded once, bounded (size,
nesting), duplicated keys and NaN refused (``docs/design.md``, "Replies")."""

from __future__ import annotations

import json
from typing import Any

from .errors import DecisionParseError

__all__ = ["MAX_NESTING", "MAX_REPLY_CHARS", "extract_json_object"]


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKeyError(key)
        out[key] = value
    return out


class _DuplicateKeyError(ValueError):
    def __init__(self, key: str) -> None:
        super().__init__(key)
        self.key = key


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a JSON number")


MAX_REPLY_CHARS = 256 * 1024
"""Replies longer than this (characters) are rejected unread, as a parse problem."""

MAX_NESTING = 64
"""JSON nested deeper than this (objects and arrays) is rejected as a parse problem."""


def _span(text: str, start: int) -> tuple[int | None, int]:
    """(index of the brace closing the one opened at ``start`` or None if the text ends first,
    deepest nesting seen). One pass, strings skipped."""
    depth = deepest = 0
    in_string = False
    escaped = False
    for index in range(start, len(text)):
        char = text[index]
        if in_string:
            if escaped:
                escaped = False
            elif char == "\\":
                escaped = True
            elif char == '"':
                in_string = False
        elif char == '"':
            in_string = True
        elif char in "{[":
            depth += 1
            deepest = max(deepest, depth)
        elif char in "}]":
            depth -= 1
            if depth == 0:
                return index, deepest
    return None, deepest


def extract_json_object(text: str) -> dict[str, Any]:
    """The one JSON object in ``text``, which may carry prose or a ```json fence around it.

    Linear in the length of ``text``: each brace-delimited span is delimited
    once and decoded once.

    Raises:
        DecisionParseError: no complete object, more than one, a duplicated
            key, NaN/Infinity, a malformed or cut-off object, nesting deeper
            than :data:`MAX_NESTING`, or a reply over :data:`MAX_REPLY_CHARS`.
    """
    if not isinstance(text, str):
        raise DecisionParseError(
            repr(text)[:200], [f"reply: expected text, got {type(text).__name__}"]
        )
    if len(text) > MAX_REPLY_CHARS:
        raise DecisionParseError(
            text[:2000],
            [f"reply: {len(text)} characters, over the {MAX_REPLY_CHARS}-character limit"],
        )
    decoder = json.JSONDecoder(object_pairs_hook=_no_duplicates, parse_constant=_reject_constant)
    found: list[dict[str, Any]] = []
    first_failure: str | None = None
    start = text.find("{")
    while start != -1:
        end, deepest = _span(text, start)
        if deepest > MAX_NESTING:
            raise DecisionParseError(
                text, [f"reply: JSON nested {deepest} levels deep, over the limit of {MAX_NESTING}"]
            )
        if end is None:
            if not found:
                raise DecisionParseError(
                    text,
                    [
                        f"reply: the JSON object starting at character {start} is cut off: "
                        "the reply ends before the object is closed"
                    ],
                )
            break  # prose after the object opens a brace it never closes: not an object
        try:
            value, stop = decoder.raw_decode(text[: end + 1], start)
        except _DuplicateKeyError as err:
            raise DecisionParseError(text, [f"{err.key}: the key appears more than once"]) from err
        except json.JSONDecodeError as err:
            if first_failure is None:
                first_failure = (
                    f"reply: the JSON object starting at character {start} is malformed: "
                    f"{err.msg} (character {err.pos})"
                )
        except ValueError as err:
            raise DecisionParseError(text, [f"reply: {err}"]) from err
        else:
            if stop == end + 1 and isinstance(value, dict):
                found.append(value)
        start = text.find("{", end + 1)
    if not found:
        if first_failure is not None:
            raise DecisionParseError(text, [first_failure])
        raise DecisionParseError(text, ["reply: no JSON object found; answer with one JSON object"])
    if len(found) > 1:
        raise DecisionParseError(
            text, [f"reply: expected exactly one JSON object, found {len(found)}"]
        )
    return found[0]
