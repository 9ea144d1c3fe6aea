"""Reading a decision reply as it streams: each top-level key reported once its value is whole,
the action validated before the history arrives, the whole reply judged by the phase's parser."""

from __future__ import annotations

import io
import json
from typing import Any

from ._checks import loads_or_none
from .decisions import MAX_REPLY_CHARS
from .errors import DecisionParseError, InvalidInputError
from .phases import PHASES, Decision, Phase, ReplyRules, phase_named

__all__ = ["ReplyReader"]


class ReplyReader:
    """Reads a decision reply as it streams, reporting each top-level key once its value is whole.

    ``feed(delta)`` takes the next piece of text and returns the ``(key,
    value)`` pairs completed by it (never a partial value). :meth:`action`
    gives the decision as soon as every key before the history keys has
    arrived (for a step: Thought, Prediction, Selected Image, Action Option,
    Degree, Safe Distance, Confuse), validated exactly as the full parser
    would, with a placeholder history. :meth:`finish` parses the whole text
    with the phase's parser, so duplicate keys, trailing garbage and every
    other problem are judged at the end as they always are.

    Each character is looked at once (``feed`` is linear in the delta, not in
    the text so far); past :data:`~fastsmartway.decisions.MAX_REPLY_CHARS` the
    reader stops keeping text and :meth:`finish` reports the reply as too long.

    Args:
        phase: a decision :class:`~fastsmartway.Phase` or its name.
        rules: what was shown and asked (:class:`~fastsmartway.phases.ReplyRules`, as
            ``AgentConfig.reply_rules`` gives them: the lean profile already applied only where
            the phase table says); by default the phase's images (``PhaseSpec.images``) with
            every option and mechanism on.

    Raises:
        InvalidInputError: an unknown phase, or rules that are not ReplyRules.
    """

    def __init__(self, phase: Phase | str, rules: ReplyRules | None = None) -> None:
        self.spec = PHASES[phase_named(phase)]
        if rules is not None and not isinstance(rules, ReplyRules):
            raise InvalidInputError(f"rules: expected ReplyRules, got {type(rules).__name__}")
        self.rules = ReplyRules(self.spec.images) if rules is None else rules
        self.phase = self.spec.phase
        self.keys = self.spec.reply_keys(self.rules)
        self.action_keys = self.spec.action_keys(self.rules)
        self.values: dict[str, Any] = {}
        self._text = io.StringIO()
        self._length = 0
        self._overflow = False
        self._token: list[str] = []  # the key or value being read
        self._state = "prose"  # prose, key, colon, value, done
        self._depth = 0
        self._in_string = False
        self._escaped = False
        self._key: str | None = None

    @property
    def text(self) -> str:
        """Everything fed so far (up to the reply limit)."""
        return self._text.getvalue()

    def feed(self, delta: str) -> list[tuple[str, Any]]:
        """Take the next piece of the reply; the top-level pairs it completed, in order."""
        if self._overflow:
            return []
        if self._length + len(delta) > MAX_REPLY_CHARS:
            self._overflow = True
            delta = delta[: MAX_REPLY_CHARS + 1 - self._length]
        self._text.write(delta)
        self._length += len(delta)
        completed: list[tuple[str, Any]] = []
        for char in delta:
            self._char(char, completed)
        return completed

    def _char(self, char: str, completed: list[tuple[str, Any]]) -> None:
        state = self._state
        if state == "prose":
            if char == "{":
                self._state = "key"
        elif state == "key":
            if self._in_string:
                self._token.append(char)
                self._string_char(char)
                if not self._in_string:
                    self._key = loads_or_none("".join(self._token))
                    self._state = "colon"
            elif char == '"':
                self._in_string = True
                self._token = [char]
            elif char == "}":
                self._state = "done"
        elif state == "colon":
            if char == ":":
                self._state = "value"
                self._token = []
                self._depth = 0
        elif state == "value":
            if not self._in_string and self._depth == 0 and char in ",}":
                self._value_ended(completed)
                self._state = "key" if char == "," else "done"
                return
            self._token.append(char)
            if self._in_string:
                self._string_char(char)
            elif char == '"':
                self._in_string = True
            elif char in "{[":
                self._depth += 1
            elif char in "}]" and self._depth > 0:
                self._depth -= 1

    def _value_ended(self, completed: list[tuple[str, Any]]) -> None:
        raw = "".join(self._token).strip()
        if isinstance(self._key, str) and raw:
            value = loads_or_none(raw)
            if value is not None or raw == "null":
                self.values.setdefault(self._key, value)
                completed.append((self._key, value))

    def _string_char(self, char: str) -> None:
        if self._escaped:
            self._escaped = False
        elif char == "\\":
            self._escaped = True
        elif char == '"':
            self._in_string = False

    @property
    def action_complete(self) -> bool:
        """Every key before the history keys has arrived."""
        return all(key in self.values for key in self.action_keys)

    def action(self) -> Decision | None:
        """The decision from the action keys, with a placeholder history; None until they are all
        in.

        Raises:
            DecisionParseError: the action keys do not make a valid decision (the
                same problems the full parser would report about them).
        """
        if not self.action_complete:
            return None
        data = self.spec.placeholder({key: self.values[key] for key in self.action_keys})
        return self.spec.parse(json.dumps(data), self.rules)

    def finish(self) -> Decision:
        """The whole reply, parsed by the phase's own parser.

        Raises:
            DecisionParseError: as the full parser (a reply over the limit included).
        """
        text = self.text
        if self._overflow:
            raise DecisionParseError(
                text[:2000],
                [f"reply: over the {MAX_REPLY_CHARS}-character limit; read no further"],
            )
        return self.spec.parse(text, self.rules)
