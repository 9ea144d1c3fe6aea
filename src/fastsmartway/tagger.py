"""Object tags: from the MLLM itself (one request for all images of a step), or from RAM
(Recognize Anything, the paper's tagger) behind a small seam."""

from __future__ import annotations

import contextlib
import json
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from .decisions import extract_json_object
from .errors import DecisionParseError, InvalidInputError
from .protocols import MLLM, Usage
from .render import PromptLibrary, TaggingContext

__all__ = ["MLLMTagger", "RAMTagger", "parse_tags", "tagging_schema"]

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
        self.last_usage: Usage | None = None

    def tag(self, images: Sequence[npt.NDArray[np.uint8] | bytes]) -> list[list[str]]:
        images = tuple(images)
        if not images:
            return []
        prompt = self.library.render_tagging(TaggingContext(images, self.max_tags))
        schema = tagging_schema(len(images)) if self.structured_output else None
        self.last_usage = None
        completion = self.mllm.complete(prompt, response_schema=schema)
        self.last_usage = completion.usage  # the navigator records it with the step
        return parse_tags(completion.text, len(images), self.max_tags)

    def __repr__(self) -> str:
        return f"MLLMTagger({self.mllm!r}, max_tags={self.max_tags})"


RAM_INSTALL = (
    "the RAM tagger needs the recognize-anything package, which is not on the package index: "
    "pip install git+https://github.com/xinyu1205/recognize-anything (with torch and "
    "torchvision), and its weights (ram_plus_swin_large_14m.pth or ram_swin_large_14m.pth) "
    "from its README"
)


def _ram_tags(text: str, max_tags: int) -> list[str]:
    """RAM's answer for one image, ``"a | b | c"``, as normalised names (first kept)."""
    kept: list[str] = []
    for part in text.split("|"):
        name = _normalise(part)
        if name and len(name) <= MAX_NAME_CHARS and name not in kept:
            kept.append(name)
    return kept[:max_tags]


def _ram_settings(weights: str | Path, variant: str, image_size: int, vit: str) -> Path:
    """The weights' path, once it and the settings are known to be ones RAM has."""
    path = Path(weights)
    if not path.is_file():
        raise InvalidInputError(f"--ram-weights {path}: no such file; {RAM_INSTALL}")
    choices = (("variant", variant, ("ram_plus", "ram")), ("image_size", image_size, (384, 224)),
               ("vit", vit, ("swin_l", "swin_b")))  # fmt: skip
    for label, value, allowed in choices:
        if value not in allowed:
            raise InvalidInputError(f"RAM {label}: expected one of {allowed}, got {value!r}")
    return path


class RAMTagger:
    """A :class:`~fastsmartway.Tagger` running RAM or RAM++ (Recognize Anything), the paper's
    object tagger, on each image.

    The seam is ``recognise(image) -> str``: RAM's English answer for one PIL image, tags
    joined by ``" | "`` (``ram.inference_ram(...)[0]``). :meth:`load` builds it from the
    ``ram`` package's own API (``ram.models.ram_plus`` / ``ram.models.ram``,
    ``ram.get_transform``, ``ram.inference_ram``) and weights at a path the user gives; tests
    inject a stand-in. Names are lowercased, deduplicated and cut to ``max_tags`` per image,
    in RAM's order.

    Args:
        recognise: RAM on one image.
        max_tags: names kept per image.
        name: what the records call it.
    """

    def __init__(
        self, recognise: Callable[[Any], str], *, max_tags: int = 10, name: str = "ram"
    ) -> None:
        if not callable(recognise):
            raise InvalidInputError(f"recognise: expected a callable, got {recognise!r}")
        if isinstance(max_tags, bool) or not isinstance(max_tags, int) or max_tags < 1:
            raise InvalidInputError(f"max_tags: expected a positive integer, got {max_tags!r}")
        self.recognise, self.max_tags, self.name = recognise, max_tags, name
        self.last_usage: Usage | None = None  # a local model: no tokens, no dollars

    @classmethod
    def load(
        cls,
        weights: str | Path,
        *,
        variant: str = "ram_plus",
        image_size: int = 384,
        vit: str = "swin_l",
        device: str | None = None,
        max_tags: int = 10,
    ) -> RAMTagger:
        """RAM from the ``ram`` package with the weights at ``weights``.

        ``variant`` is ``"ram_plus"`` (RAM++) or ``"ram"``; ``image_size`` 384 or 224 and
        ``vit`` ``"swin_l"`` or ``"swin_b"`` as the weights were trained (the package has
        configurations for those only); ``device`` "cuda" or "cpu" (default: cuda when
        torch sees a GPU). What the package prints while loading goes to stderr. Its text
        encoder's tokenizer (``bert-base-uncased``) comes from the Hugging Face cache, so a
        machine without internet needs it cached beforehand.

        Raises:
            InvalidInputError: the weights are not a file, a setting the package does not
                have, the package (or torch) is not installed, or loading failed (the
                message names the weights).
        """
        path = _ram_settings(weights, variant, image_size, vit)
        try:
            import ram
            import ram.models
        except ImportError as err:
            raise InvalidInputError(f"{RAM_INSTALL} ({err})") from err
        if device is None:
            try:
                import torch
            except ImportError as err:
                raise InvalidInputError(f"{RAM_INSTALL} ({err})") from err
            device = "cuda" if torch.cuda.is_available() else "cpu"
        build = getattr(ram.models, variant)
        try:
            with contextlib.redirect_stdout(sys.stderr):  # the package prints as it loads
                model = build(pretrained=str(path), image_size=image_size, vit=vit)
                model.eval()
                model = model.to(device)
        except Exception as err:  # torch, the checkpoint, the tokenizer: one typed line
            raise InvalidInputError(
                f"RAM ({variant}, {vit}, {image_size}) from {path}: cannot load it: "
                f"{type(err).__name__}: {err}"
            ) from err
        transform = ram.get_transform(image_size=image_size)

        def recognise(image: Any) -> str:
            english, _ = ram.inference_ram(transform(image).unsqueeze(0).to(device), model)
            return str(english)

        return cls(recognise, max_tags=max_tags, name=f"{variant}:{path.name}")

    def tag(self, images: Sequence[npt.NDArray[np.uint8] | bytes]) -> list[list[str]]:
        import io

        from PIL import Image

        out = []
        for image in images:
            if isinstance(image, (bytes, bytearray)):
                picture: Any = Image.open(io.BytesIO(image))
            else:
                picture = Image.fromarray(np.asarray(image, dtype=np.uint8))
            out.append(_ram_tags(self.recognise(picture), self.max_tags))
        return out

    def __repr__(self) -> str:
        return f"RAMTagger({self.name!r}, max_tags={self.max_tags})"
