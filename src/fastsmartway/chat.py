"""The provider-neutral prompt: an immutable sequence of messages of text and image parts.

Images stay as arrays or already-encoded JPEG bytes here; encoding them for a
wire format belongs to the MLLM client.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from ._checks import jpeg_or_rgb
from .errors import InvalidInputError

__all__ = ["ImagePart", "Message", "Part", "Prompt", "Role", "TextPart"]

Role = Literal["system", "user", "assistant"]
_ROLES = ("system", "user", "assistant")


@dataclass(frozen=True, slots=True)
class TextPart:
    """A piece of text."""

    text: str

    def __post_init__(self) -> None:
        if not isinstance(self.text, str):
            raise InvalidInputError(
                f"TextPart.text: expected a str, got {type(self.text).__name__}"
            )


@dataclass(frozen=True, slots=True, eq=False)
class ImagePart:
    """One image: an ``(H, W, 3)`` uint8 RGB array or JPEG bytes, with its label.

    ``label`` names the image for traces and clients ("Image 2 (go forward)");
    in a rendered prompt the part is preceded by a :class:`TextPart` carrying
    the same label and a colon. Two image parts are equal when their labels
    and pixels (or bytes) are equal.
    """

    image: npt.NDArray[np.uint8] | bytes
    label: str

    def __post_init__(self) -> None:
        object.__setattr__(self, "image", jpeg_or_rgb("ImagePart.image", self.image))
        if not isinstance(self.label, str):
            raise InvalidInputError(f"ImagePart.label: expected a str, got {self.label!r}")

    def data(self) -> bytes:
        """The bytes that identify the image: the JPEG, or the shape and pixels of the array."""
        if isinstance(self.image, bytes):
            return self.image
        shape = "x".join(str(n) for n in self.image.shape).encode()
        return shape + b":" + np.ascontiguousarray(self.image).tobytes()

    def describe(self) -> str:
        """A short description for text dumps: label and size."""
        if isinstance(self.image, bytes):
            return f"[image: {self.label}, jpeg {len(self.image)} bytes]"
        height, width, _ = self.image.shape
        return f"[image: {self.label}, {width}x{height} rgb]"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ImagePart):
            return NotImplemented
        return self.label == other.label and self.data() == other.data()

    def __hash__(self) -> int:
        return hash((self.label, hashlib.sha256(self.data()).digest()))

    def __repr__(self) -> str:
        return f"ImagePart({self.describe()})"


Part = TextPart | ImagePart


@dataclass(frozen=True, slots=True)
class Message:
    """One chat message: a role and its parts, in order."""

    role: Role
    parts: tuple[Part, ...]

    def __post_init__(self) -> None:
        if self.role not in _ROLES:
            raise InvalidInputError(f"Message.role: expected one of {_ROLES}, got {self.role!r}")
        parts = tuple(self.parts)
        for i, part in enumerate(parts):
            if not isinstance(part, (TextPart, ImagePart)):
                raise InvalidInputError(
                    f"Message.parts[{i}]: expected a TextPart or ImagePart, got {type(part).__name__}"
                )
        object.__setattr__(self, "parts", parts)

    @property
    def text(self) -> str:
        """The message's text parts joined (images left out)."""
        return "".join(p.text for p in self.parts if isinstance(p, TextPart))

    @property
    def images(self) -> tuple[ImagePart, ...]:
        return tuple(p for p in self.parts if isinstance(p, ImagePart))


@dataclass(frozen=True, slots=True)
class Prompt(Sequence[Message]):
    """An immutable sequence of messages, as sent to an MLLM.

    Attributes:
        messages: the messages, in order.
        phase: what the prompt asks for, set by the renderer: ``"initial"``,
            ``"step"``, ``"disambiguation"`` or ``"tagging"`` (None for a
            hand-made prompt). A re-ask keeps its prompt's phase.
        reply_keys: the top-level JSON keys the reply must have, in the order
            the prompt asks for them (empty when not a decision prompt).

    ``phase`` and ``reply_keys`` are metadata for MLLM adapters and
    baselines; they are not sent and not part of :meth:`fingerprint`.
    """

    messages: tuple[Message, ...]
    phase: str | None = None
    reply_keys: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "reply_keys", tuple(self.reply_keys))
        messages = tuple(self.messages)
        if not messages:
            raise InvalidInputError("Prompt.messages: expected at least one message, got none")
        for i, message in enumerate(messages):
            if not isinstance(message, Message):
                raise InvalidInputError(
                    f"Prompt.messages[{i}]: expected a Message, got {type(message).__name__}"
                )
        object.__setattr__(self, "messages", messages)

    def __getitem__(self, index):  # type: ignore[no-untyped-def]
        return self.messages[index]

    def __len__(self) -> int:
        return len(self.messages)

    def __iter__(self) -> Iterator[Message]:
        return iter(self.messages)

    @property
    def char_count(self) -> int:
        """Characters of text over all messages."""
        return sum(len(p.text) for m in self.messages for p in m.parts if isinstance(p, TextPart))

    @property
    def image_count(self) -> int:
        return sum(1 for m in self.messages for p in m.parts if isinstance(p, ImagePart))

    def fingerprint(self) -> str:
        """SHA-256 over roles, texts and image bytes: equal prompts have equal fingerprints."""
        digest = hashlib.sha256()
        for message in self.messages:
            digest.update(b"\x00role:" + message.role.encode())
            for part in message.parts:
                if isinstance(part, TextPart):
                    digest.update(b"\x00text:" + part.text.encode())
                else:
                    digest.update(b"\x00image:" + part.label.encode() + b"\x00" + part.data())
        return digest.hexdigest()

    def dump(self) -> str:
        """A readable text form: role headers, text as is, each image on its own line as
        ``[image: label, size]``."""
        lines = []
        for message in self.messages:
            lines.append(f"===== {message.role} =====")
            text = ""
            for part in message.parts:
                if isinstance(part, TextPart):
                    text += part.text
                else:
                    text += (
                        ("" if text.endswith("\n") or not text else "\n") + part.describe() + "\n"
                    )
            lines.append(text.rstrip("\n"))
        return "\n".join(lines) + "\n"

    def appended(self, *messages: Message) -> Prompt:
        """A new prompt with ``messages`` added at the end; this one is unchanged."""
        return Prompt(self.messages + tuple(messages), self.phase, self.reply_keys)
