"""Counting a prompt's tokens offline: text with the o200k tokenizer (GPT-4o's), images by detail.

Text tokens come from ``bpe-openai`` (the optional extra ``fastsmartway[tokens]``), which
bundles the o200k vocabulary in its wheel: nothing is downloaded at run time. Image tokens
follow OpenAI's published rule for GPT-4o: 85 at ``detail="low"``; at ``"high"`` the image is
scaled to fit 2048 x 2048, then its shorter side to 768, and costs 85 + 170 per 512-pixel
tile. Chat formatting adds a few tokens per message (3, and 3 to prime the reply), as in
OpenAI's cookbook. Counts are estimates of what the server bills; the server's usage block is
the truth (``docs/latency.md``).
"""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from .chat import ImagePart, Prompt, TextPart
from .errors import InvalidInputError

__all__ = [
    "PromptTokens",
    "count_prompt_tokens",
    "count_text_tokens",
    "image_tokens",
    "shared_prefix_tokens",
]

PER_MESSAGE = 3
"""Tokens of chat formatting per message (role and separators)."""
REPLY_PRIMING = 3
"""Tokens that prime the assistant's reply."""


@functools.lru_cache(maxsize=1)
def _encoding() -> Any:
    # bpe-openai 0.1.4 loads its bundled vocabularies (at import) with
    # importlib.resources.open_binary, deprecated since Python 3.11; that warning is the
    # tokenizer's own, not ours to surface
    with warnings.catch_warnings():
        warnings.filterwarnings(
            "ignore", message="open_binary is deprecated", category=DeprecationWarning
        )
        try:
            import bpe_openai
        except ImportError as err:
            raise InvalidInputError(
                "token counting needs the optional tokenizer: pip install 'fastsmartway[tokens]' "
                "(bpe-openai, which bundles the o200k vocabulary)"
            ) from err
        return bpe_openai.get_encoding("o200k_base")


def count_text_tokens(text: str) -> int:
    """o200k tokens of ``text``.

    Raises:
        InvalidInputError: ``text`` is not a str, or the tokenizer extra is missing.
    """
    if not isinstance(text, str):
        raise InvalidInputError(f"text: expected a str, got {type(text).__name__}")
    return len(_encoding().encode_ordinary(text)) if text else 0


def image_tokens(width: int, height: int, detail: str = "low") -> int:
    """GPT-4o's tokens for an image of ``width`` x ``height`` pixels at ``detail``.

    ``"auto"`` counts as ``"high"`` (the server decides; this is the upper bound).

    Raises:
        InvalidInputError: a size that is not positive, or an unknown detail.
    """
    if detail not in ("low", "high", "auto"):
        raise InvalidInputError(f"detail: expected 'low', 'high' or 'auto', got {detail!r}")
    if width < 1 or height < 1:
        raise InvalidInputError(f"image size: expected positive pixels, got {width}x{height}")
    if detail == "low":
        return 85
    scale = min(1.0, 2048.0 / max(width, height))
    w, h = width * scale, height * scale
    scale = min(1.0, 768.0 / min(w, h))
    w, h = w * scale, h * scale
    return 85 + 170 * math.ceil(w / 512.0) * math.ceil(h / 512.0)


def _image_size(part: ImagePart) -> tuple[int, int]:
    if isinstance(part.image, bytes):
        import io

        from PIL import Image

        with Image.open(io.BytesIO(part.image)) as image:
            width, height = image.size
            return int(width), int(height)
    height, width = part.image.shape[:2]
    return int(width), int(height)


@dataclass(frozen=True, slots=True)
class PromptTokens:
    """A prompt's input tokens, counted offline.

    Attributes:
        messages: ``(role, text tokens, image tokens)`` per message, in order.
        sections: text tokens per named section of the rendered prompt:
            ``system``, ``instruction``, ``image labels``, ``sentences``,
            ``history`` and ``other`` (the rest of the user text).
        images: image tokens in all.
        formatting: chat-formatting tokens.
        total: everything a server would bill as prompt tokens (estimate).
    """

    messages: tuple[tuple[str, int, int], ...]
    sections: dict[str, int]
    images: int
    formatting: int
    total: int


def _section_of(line: str) -> str:
    stripped = line.strip()
    if stripped.startswith("Instruction:"):
        return "instruction"
    if stripped.startswith("- If you ") or stripped.startswith("If you "):
        return "sentences"
    if stripped.startswith(("Image ", "Objects in Image")):
        return "image labels"
    if stripped.startswith(
        ("- Trajectory Summary", "- Instruction Progress", "  - ", "- Observed objects",
         "- Previous ", "History:")
    ):  # fmt: skip
        return "history"
    return "other"


def count_prompt_tokens(prompt: Prompt, detail: str = "low") -> PromptTokens:
    """The input tokens of ``prompt``: per message, per section, images and formatting.

    Raises:
        InvalidInputError: not a Prompt, an unknown detail, or the tokenizer extra is missing.
    """
    if not isinstance(prompt, Prompt):
        raise InvalidInputError(f"prompt: expected a Prompt, got {type(prompt).__name__}")
    per_message = []
    sections = dict.fromkeys(
        ("system", "instruction", "image labels", "sentences", "history", "other"), 0
    )
    images = 0
    for message in prompt.messages:
        text_tokens = count_text_tokens(message.text)
        image_count = 0
        for part in message.parts:
            if isinstance(part, ImagePart):
                image_count += image_tokens(*_image_size(part), detail=detail)
        per_message.append((message.role, text_tokens, image_count))
        images += image_count
        if message.role == "system":
            sections["system"] += text_tokens
            continue
        for part in message.parts:
            if isinstance(part, TextPart):
                for line in part.text.splitlines(keepends=True):
                    sections[_section_of(line)] += count_text_tokens(line)
    formatting = PER_MESSAGE * len(prompt.messages) + REPLY_PRIMING
    total = sum(t for _, t, _ in per_message) + images + formatting
    return PromptTokens(tuple(per_message), sections, images, formatting, total)


def shared_prefix_tokens(prompts: Sequence[Prompt]) -> int:
    """Text tokens of the longest prefix (system text, then the first user text up to its first
    difference or image) that every prompt in ``prompts`` shares: what a prefix cache reuses."""
    texts = []
    for prompt in prompts:
        text = ""
        for message in prompt.messages:
            stop = False
            for part in message.parts:
                if not isinstance(part, TextPart):
                    stop = True
                    break
                text += part.text
            if stop:
                break
            text += "\x00"  # a message boundary
        texts.append(text)
    if not texts:
        return 0
    shared = texts[0]
    for text in texts[1:]:
        n = 0
        while n < min(len(shared), len(text)) and shared[n] == text[n]:
            n += 1
        shared = shared[:n]
    return count_text_tokens(shared.replace("\x00", ""))
