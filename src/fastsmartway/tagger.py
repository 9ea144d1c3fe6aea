"""Object tags from the MLLM itself: one request for all images of a step."""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from .decisions import extract_json_object
from .errors import DecisionParseError, InvalidInputError
from .protocols import MLLM
from .render import PromptLibrary, TaggingContext

__all__ = ["MLLMTagger", "parse_tags", "tagging_schema"]

MAX_NAME_CHARS = 40


def tagging_schema(n_images: int) -> dict[str, Any]:
    """The strict ``json_schema`` entry for a tagging reply of ``n_images`` images."""
    properties = {
        f"Image {i}": {"type": "array", "items": {"type": "string"}} for i in range(1, n_images + 1)
    }
    return {
        "name": "object_tags",
        "strict": True,
        "schema": {
            "type": "object",
            "properties": properties,
            "required": list(properties),
            "additionalProperties": False,
        },
    }


def _normalise(name: str) -> str:
    return re.sub(r"\s+", " ", name.strip().lower())


def parse_tags(text: str, n_images: int, max_tags: int = 10) -> list[list[str]]:
    """The tag lists of a tagging reply: ``{"Image 1": [...], ..., "Image n": [...]}``.

    Names are lowercased, whitespace-collapsed, deduplicated (first kept) and
    at most ``max_tags`` per image are kept, most visible (first) first.

    Raises:
        DecisionParseError: a missing or extra key, a value that is not a list
            of strings, or a name longer than 40 characters.
    """
    obj = extract_json_object(text)
    problems = []
    expected = [f"Image {i}" for i in range(1, n_images + 1)]
    for key in obj:
        if key not in expected:
            problems.append(f"{key}: unknown key (expected {expected[0]} to {expected[-1]})")
    out: list[list[str]] = []
    for key in expected:
        if key not in obj:
            problems.append(f"{key}: missing")
            out.append([])
            continue
        names = obj[key]
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            problems.append(f"{key}: expected a list of object names, got {json.dumps(names)[:60]}")
            out.append([])
            continue
        kept: list[str] = []
        for name in names:
            clean = _normalise(name)
            if len(clean) > MAX_NAME_CHARS:
                problems.append(
                    f"{key}: {clean[:20]!r}... is not a short object name (over {MAX_NAME_CHARS} characters)"
                )
            elif clean and clean not in kept:
                kept.append(clean)
        out.append(kept[:max_tags])
    if problems:
        raise DecisionParseError(text, problems)
    return out


class MLLMTagger:
    """A :class:`~fastsmartway.Tagger` that asks ``mllm`` for the objects in every image at once.

    Args:
        mllm: any :class:`~fastsmartway.MLLM`.
        max_tags: names kept per image.
        library: the prompt templates (its ``tagging.j2``).
        structured_output: pass the reply's JSON Schema to the MLLM.

    Raises (from ``tag``):
        DecisionParseError: a malformed reply.
        MLLMError: the request failed.
    """

    def __init__(
        self,
        mllm: MLLM,
        *,
        max_tags: int = 10,
        library: PromptLibrary | None = None,
        structured_output: bool = True,
    ) -> None:
        if not callable(getattr(mllm, "complete", None)):
            raise InvalidInputError(
                f"mllm: expected an object with a complete() method, got {mllm!r}"
            )
        if isinstance(max_tags, bool) or not isinstance(max_tags, int) or max_tags < 1:
            raise InvalidInputError(f"max_tags: expected a positive integer, got {max_tags!r}")
        self.mllm = mllm
        self.max_tags = max_tags
        self.library = PromptLibrary() if library is None else library
        self.structured_output = structured_output

    def tag(self, images: Sequence[npt.NDArray[np.uint8] | bytes]) -> list[list[str]]:
        images = tuple(images)
        if not images:
            return []
        prompt = self.library.render_tagging(TaggingContext(images, self.max_tags))
        schema = tagging_schema(len(images)) if self.structured_output else None
        completion = self.mllm.complete(prompt, response_schema=schema)
        return parse_tags(completion.text, len(images), self.max_tags)

    def __repr__(self) -> str:
        return f"MLLMTagger({self.mllm!r}, max_tags={self.max_tags})"
