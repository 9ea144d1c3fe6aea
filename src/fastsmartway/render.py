"""Rendering the navigation prompts from Jinja templates: typed context in, :class:`Prompt` out.

Rendering is deterministic, not pure: the same context and templates give the same prompt and
nothing is written, but a :class:`PromptLibrary` reads its template files (Jinja's loader caches
them) and each render counts its ``range()`` items in a thread-local budget (reset at the start
of every render, so concurrent renders in other threads do not share it). Templates live in the top-level
``prompts/`` folder of the repository (shipped as ``fastsmartway/prompts``);
``PromptLibrary(template_dir=...)`` lets a user override any of them.
"""

from __future__ import annotations

import functools
import os
import re
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import jinja2
import jinja2.exceptions
import jinja2.sandbox
import numpy as np
import numpy.typing as npt

from .actions import ACTION_OPTIONS, OPTIONS
from .camera import View
from .chat import ImagePart, Message, Part, Prompt, TextPart
from .decisions import FRONTAL_IMAGES, Subgoal, UpdatedHistory
from .describe import SpatialDescription, direction_label
from .errors import DecisionParseError, InvalidInputError, TemplateError
from .phases import PHASES, TAGGING, Phase, ReplyRules

__all__ = [
    "DisambiguationContext",
    "InitialContext",
    "Observation",
    "PromptLibrary",
    "StepContext",
    "TaggingContext",
    "reask",
]

Image = npt.NDArray[np.uint8] | bytes


def _as_tags(tags: Any, n_images: int) -> tuple[tuple[str, ...], ...]:
    if tags is None:
        return tuple(() for _ in range(n_images))
    out = tuple(tuple(str(name) for name in names) for names in tags)
    if len(out) != n_images:
        raise InvalidInputError(f"tags: expected one list per image ({n_images}), got {len(out)}")
    return out


@dataclass(frozen=True, slots=True)
class Observation:
    """What the model is shown of the surroundings at one step.

    Attributes:
        images: RGB images, ``(H, W, 3)`` uint8 arrays or JPEG bytes, in
            prompt order (image 1 first).
        labels: each image's direction ("go forward", "turn left 30 degrees").
        tags: the object names recognised in each image.
        sentences: the spatial sentences (5 frontal or one per panorama view).
    """

    images: tuple[Image, ...]
    labels: tuple[str, ...]
    tags: tuple[tuple[str, ...], ...]
    sentences: tuple[str, ...]

    def __post_init__(self) -> None:
        images = tuple(self.images)
        labels = tuple(self.labels)
        if not images:
            raise InvalidInputError("Observation.images: expected at least one image, got none")
        if len(labels) != len(images):
            raise InvalidInputError(
                f"Observation.labels: expected one label per image ({len(images)}), got {len(labels)}"
            )
        for i, image in enumerate(images):
            ImagePart(image, f"image {i + 1}")  # validates the array or JPEG bytes
        object.__setattr__(self, "images", images)
        object.__setattr__(self, "labels", tuple(str(x) for x in labels))
        object.__setattr__(self, "tags", _as_tags(self.tags, len(images)))
        object.__setattr__(self, "sentences", tuple(str(s) for s in self.sentences))

    @classmethod
    def from_views(
        cls,
        views: Sequence[View],
        description: SpatialDescription,
        tags: Sequence[Sequence[str]] | None = None,
    ) -> Observation:
        """Images and labels from the views (their ``rgb`` and ``yaw_deg``), sentences from
        the description.

        Raises:
            InvalidInputError: a view has no RGB image, or the tags do not match.
        """
        images = []
        for i, view in enumerate(views):
            if view.rgb is None:
                raise InvalidInputError(
                    f"views[{i}]: the prompt needs an RGB image, this View has none"
                )
            images.append(view.rgb)
        labels = tuple(direction_label(view.yaw_deg) for view in views)
        return cls(tuple(images), labels, _as_tags(tags, len(images)), description.sentences)


@dataclass(frozen=True, slots=True)
class InitialContext:
    """The first step: the instruction and a panorama (12 views in the paper).

    ``fpbr`` and ``disambiguation`` switch the two uncertainty-aware
    mechanisms on or off in the shared task description; ``clamped`` says whether the
    robot clamps forward motions (as :class:`StepContext`).
    """

    instruction: str
    observation: Observation
    fpbr: bool = True
    disambiguation: bool = True
    clamped: bool = True
    prediction: bool = True


@dataclass(frozen=True, slots=True)
class StepContext:
    """A frontal step: three images (1 = left/+30, 2 = front, 3 = right/-30) and the carried context.

    Attributes:
        instruction: the instruction text.
        observation: three frontal images, their tags and the five sentences.
        history: the Trajectory Summary and Instruction Progress carried from
            the previous decision (None before any).
        observed_objects: object names seen so far in the episode.
        previous_selected_image, previous_thought, previous_prediction: from
            the previous decision; the prediction is shown only with FPBR and ``prediction``.
        options: the offered option letters, a subset of ``"ABCDE"``.
        step_index: 1 for the first frontal step.
        clamped: the robot clamps every forward motion (the ``safe`` motion profile): the
            task description then says so; under the paper's profile it does not.
        profile: ``"paper"`` (the paper's reply) or ``"lean"``: the same keys,
            a concise Thought and Prediction, and Instruction Progress listing
            only the subgoals whose status changed (``docs/latency.md``).
        prediction: with FPBR, the carried form (the step asks for a "Prediction" and shows
            the previous one); False: the paper-literal FPBR, its reasoning steps only, no
            Prediction key and no Previous Prediction input (``docs/evaluation.md``).
    """

    instruction: str
    observation: Observation
    history: UpdatedHistory | None = None
    observed_objects: tuple[str, ...] = ()
    previous_selected_image: int | None = None
    previous_thought: str | None = None
    previous_prediction: str | None = None
    options: str = OPTIONS
    step_index: int = 1
    fpbr: bool = True
    disambiguation: bool = True
    profile: str = "paper"
    clamped: bool = True
    prediction: bool = True


@dataclass(frozen=True, slots=True)
class DisambiguationContext:
    """A Disambiguation panorama with the history carried so far, and the Thought of the step
    that declared the confusion (the context of the replanning)."""

    instruction: str
    observation: Observation
    history: UpdatedHistory | None = None
    fpbr: bool = True
    disambiguation: bool = True
    previous_thought: str | None = None
    clamped: bool = True
    prediction: bool = True


@dataclass(frozen=True, slots=True)
class TaggingContext:
    """Images whose objects the MLLM tagger should list (at most ``max_tags`` each)."""

    images: tuple[Image, ...]
    max_tags: int = 10


_MARKER = re.compile("\x00IMAGE (\\d+)\x00")

MAX_RENDER_CHARS = 1_000_000
"""The longest text one template block may render (a prompt is a few thousand characters)."""
MAX_RANGE_ITEMS = 1_000_000
"""The most items ``range()`` may yield over one render (nested loops included)."""

_budget = threading.local()


def _bounded_range(*args: int) -> Iterator[int]:
    """``range`` for templates, counting every item against :data:`MAX_RANGE_ITEMS` per render
    (a user's nested ``range(100000)`` loops would otherwise hang the step)."""
    for value in range(*args):
        _budget.items = getattr(_budget, "items", 0) + 1
        if _budget.items > MAX_RANGE_ITEMS:
            raise jinja2.exceptions.SecurityError(
                f"loops over range() went past {MAX_RANGE_ITEMS} items in one render"
            )
        yield value


class _BoundedSandbox(jinja2.sandbox.ImmutableSandboxedEnvironment):
    """The immutable sandbox, with repetition (``'x' * 4e9``, ``2 ** 10**9``) bounded too."""

    intercepted_binops = frozenset({"*", "**"})

    def call_binop(self, context: Any, operator: str, left: Any, right: Any) -> Any:
        sized = next((v for v in (left, right) if isinstance(v, (str, list, tuple))), None)
        count = right if sized is left else left
        repeated = operator == "*" and sized is not None and isinstance(count, (int, float))
        if repeated and len(sized) * max(0.0, float(count)) > MAX_RENDER_CHARS:  # type: ignore[arg-type]
            raise jinja2.exceptions.SecurityError(
                f"a repetition of {len(sized)} x {count:g} is over {MAX_RENDER_CHARS} items"  # type: ignore[arg-type]
            )
        if operator == "**" and isinstance(right, (int, float)) and abs(right) > 4096:
            raise jinja2.exceptions.SecurityError(f"an exponent of {right:g} is refused")
        return super().call_binop(context, operator, left, right)


def _joined(pieces: Iterator[str], name: str) -> str:
    """A block's rendered text, stopped at :data:`MAX_RENDER_CHARS`."""
    out: list[str] = []
    size = 0
    for piece in pieces:
        size += len(piece)
        if size > MAX_RENDER_CHARS:
            raise TemplateError(name, f"renders over {MAX_RENDER_CHARS} characters")
        out.append(piece)
    return "".join(out).strip()


def _image_marker(index: int) -> str:
    return f"\x00IMAGE {int(index)}\x00"


def _default_template_dir() -> str:
    """The package's templates: inside the installed package (wheel, or a wheel built from
    the sdist), else the repository's top-level ``prompts/`` next to ``src/`` (an editable
    install or a source checkout)."""
    packaged = resources.files("fastsmartway").joinpath("prompts")
    if packaged.is_dir():
        return str(packaged)
    source = Path(__file__).resolve().parent.parent.parent / "prompts"
    if (source / "task.j2").is_file():
        return str(source)
    raise TemplateError(
        "task.j2",
        f"the package's templates are missing: neither {packaged} nor {source} holds them "
        "(reinstall fastsmartway)",
    )


def _check(value: Any, kind: type, name: str) -> None:
    if not isinstance(value, kind):
        raise InvalidInputError(
            f"context: expected a {kind.__name__}, got {type(value).__name__} for {name}"
        )


@dataclass(frozen=True)
class PromptLibrary:
    """One Jinja environment (``StrictUndefined``) over the prompt templates.

    Args:
        template_dir: a folder of the user's own templates with the package's
            names (``step.j2``, ...). Files found there win; any other template
            comes from the package, so a user can override just one.
        order: ``"paper"`` (the paper's order, the default) or
            ``"cache_friendly"``: the step prompt's fixed blocks (action
            options, decision procedure) come right after the instruction,
            ahead of everything that changes per step, so that all steps of
            an episode share a long prompt prefix that servers cache
            (``docs/latency.md``).

    Raises:
        InvalidInputError: ``template_dir`` is not a folder.
    """

    template_dir: str | os.PathLike[str] | None = None
    order: str = "paper"
    _env: jinja2.Environment = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.order not in ("paper", "cache_friendly"):
            raise InvalidInputError(
                f"order: expected 'paper' or 'cache_friendly', got {self.order!r}"
            )
        search = [_default_template_dir()]
        if self.template_dir is not None:
            path = os.fspath(self.template_dir)
            if not os.path.isdir(path):
                raise InvalidInputError(
                    f"template_dir: expected a folder of templates, got {path!r}"
                )
            search.insert(0, path)
        # sandboxed: a user's template cannot reach Python internals (docs/failures.md)
        env = _BoundedSandbox(
            loader=jinja2.FileSystemLoader(search),
            undefined=jinja2.StrictUndefined,
            autoescape=False,
            trim_blocks=True,
            lstrip_blocks=True,
            keep_trailing_newline=False,
        )
        env.globals["image"] = _image_marker
        env.globals["range"] = _bounded_range
        object.__setattr__(self, "_env", env)

    # -- rendering -----------------------------------------------------------------

    def _blocks(self, name: str, variables: dict[str, Any]) -> dict[str, str]:
        try:
            template = self._env.get_template(name)
            context = template.new_context(variables)
            _budget.items = 0
            return {
                block: _joined(render(context), name) for block, render in template.blocks.items()
            }
        except jinja2.TemplateNotFound as err:
            raise TemplateError(name, f"template not found: {err.name}") from err
        except jinja2.UndefinedError as err:
            raise TemplateError(name, f"undefined variable: {err.message}") from err
        except jinja2.TemplateSyntaxError as err:
            raise TemplateError(
                name, f"syntax error in {err.name} line {err.lineno}: {err.message}"
            ) from err
        except jinja2.exceptions.SecurityError as err:
            raise TemplateError(name, f"refused by the sandbox: {err}") from err
        except jinja2.TemplateError as err:
            raise TemplateError(name, str(err)) from err
        except RecursionError as err:
            raise TemplateError(name, "the template includes or calls itself without end") from err

    def _phase_prompt(
        self, phase: Phase, variables: dict[str, Any], observation: Observation, rules: ReplyRules
    ) -> Prompt:
        spec = PHASES[phase]
        images = self._images(observation)[1]
        return self._prompt(spec.template, variables, images, spec.name, spec.reply_keys(rules))

    def _prompt(
        self,
        name: str,
        variables: dict[str, Any],
        images: Sequence[ImagePart],
        phase: str,
        keys: tuple[str, ...] = (),
    ) -> Prompt:
        blocks = self._blocks(name, variables)
        if "user" not in blocks:
            raise TemplateError(name, "expected a {% block user %}")
        placed: list[int] = []
        messages = []
        for role in ("system", "user"):
            if role not in blocks or not blocks[role]:
                continue
            messages.append(Message(role, self._parts(name, blocks[role], images, placed)))
        missing = sorted(set(range(1, len(images) + 1)) - set(placed))
        if missing:
            raise TemplateError(name, f"images never placed with image(i): {missing}")
        return Prompt(tuple(messages), phase, keys)

    @staticmethod
    def _parts(
        name: str, text: str, images: Sequence[ImagePart], placed: list[int]
    ) -> tuple[Part, ...]:
        parts: list[Part] = []
        position = 0
        for match in _MARKER.finditer(text):
            index = int(match.group(1))
            if not 1 <= index <= len(images):
                raise TemplateError(
                    name, f"image({index}) but only {len(images)} images were given"
                )
            if index in placed:
                raise TemplateError(name, f"image({index}) is placed more than once")
            placed.append(index)
            before = text[position : match.start()]
            if before:
                parts.append(TextPart(before))
            image = images[index - 1]
            parts.append(TextPart(f"{image.label}:"))
            parts.append(image)
            position = match.end()
        if text[position:]:
            parts.append(TextPart(text[position:]))
        return tuple(parts)

    @staticmethod
    def _images(observation: Observation) -> tuple[list[dict[str, Any]], tuple[ImagePart, ...]]:
        items = []
        parts = []
        for i, (image, label, tags) in enumerate(
            zip(observation.images, observation.labels, observation.tags, strict=True), start=1
        ):
            items.append({"index": i, "label": label, "tags": list(tags)})
            parts.append(ImagePart(image, f"Image {i} ({label})"))
        return items, tuple(parts)

    @staticmethod
    def _progress(history: UpdatedHistory | None) -> tuple[str, list[Subgoal]]:
        if history is None:
            return "", []
        return history.trajectory_summary, list(history.instruction_progress)

    def _common(self, context: Any, phase: Phase, options: str = OPTIONS) -> dict[str, Any]:
        _check(context.instruction, str, "instruction")
        _check(context.observation, Observation, "observation")
        items, _ = self._images(context.observation)
        return {
            "phase": phase.value,
            "instruction": context.instruction.strip(),
            "images": items,
            "sentences": list(context.observation.sentences),
            "n_images": len(items),
            "options": [(letter, ACTION_OPTIONS[letter].meaning) for letter in options],
            "fpbr": bool(context.fpbr),
            "prediction": bool(context.fpbr) and bool(context.prediction),
            "disambiguation": bool(context.disambiguation),
            "order": self.order,
            "profile": getattr(context, "profile", "paper"),
            "clamped": bool(context.clamped),
        }

    def render_initial(self, context: InitialContext) -> Prompt:
        """The first-step prompt: task description, instruction, panorama images, tags, sentences."""
        _check(context, InitialContext, "the initial prompt")
        variables = self._common(context, Phase.INITIAL)
        rules = ReplyRules(len(context.observation.images))
        return self._phase_prompt(Phase.INITIAL, variables, context.observation, rules)

    def render_step(self, context: StepContext) -> Prompt:
        """A frontal-step prompt: the three images, sentences, options and the carried context."""
        _check(context, StepContext, "the step prompt")
        options = context.options
        if not options or any(letter not in ACTION_OPTIONS for letter in options):
            raise InvalidInputError(
                f"StepContext.options: expected letters from 'ABCDE', got {options!r}"
            )
        if context.profile not in ("paper", "lean"):
            raise InvalidInputError(
                f"StepContext.profile: expected 'paper' or 'lean', got {context.profile!r}"
            )
        if len(context.observation.images) != FRONTAL_IMAGES:
            raise InvalidInputError(
                f"StepContext.observation: expected {FRONTAL_IMAGES} frontal images, got {len(context.observation.images)}"
            )
        variables = self._common(context, Phase.STEP, options)
        summary, progress = self._progress(context.history)
        variables.update(
            step_index=context.step_index,
            observed_objects=list(context.observed_objects),
            previous_selected_image=context.previous_selected_image,
            previous_thought=context.previous_thought,
            previous_prediction=context.previous_prediction,
            trajectory_summary=summary,
            instruction_progress=progress,
        )
        rules = ReplyRules(FRONTAL_IMAGES, fpbr=bool(variables["prediction"]),
                           disambiguation=bool(context.disambiguation))  # fmt: skip
        return self._phase_prompt(Phase.STEP, variables, context.observation, rules)

    def render_disambiguation(self, context: DisambiguationContext) -> Prompt:
        """A Disambiguation prompt: like the initial one, plus the history and the paper's three asks."""
        _check(context, DisambiguationContext, "the disambiguation prompt")
        variables = self._common(context, Phase.DISAMBIGUATION)
        summary, progress = self._progress(context.history)
        variables.update(
            trajectory_summary=summary,
            instruction_progress=progress,
            previous_thought=context.previous_thought,
        )
        rules = ReplyRules(len(context.observation.images))
        return self._phase_prompt(Phase.DISAMBIGUATION, variables, context.observation, rules)

    def render_tagging(self, context: TaggingContext) -> Prompt:
        """The MLLM tagger's prompt: every image in one request."""
        _check(context, TaggingContext, "the tagging prompt")
        parts = tuple(
            ImagePart(image, f"Image {i}") for i, image in enumerate(context.images, start=1)
        )
        if not parts:
            raise InvalidInputError("TaggingContext.images: expected at least one image, got none")
        items = [{"index": i, "label": f"Image {i}"} for i in range(1, len(parts) + 1)]
        variables = {"images": items, "max_tags": context.max_tags}
        return self._prompt("tagging.j2", variables, parts, TAGGING)

    def render(self, context: InitialContext | StepContext | DisambiguationContext) -> Prompt:
        """The decision prompt of ``context``'s phase (the context's type says which)."""
        if isinstance(context, InitialContext):
            return self.render_initial(context)
        if isinstance(context, StepContext):
            return self.render_step(context)
        if isinstance(context, DisambiguationContext):
            return self.render_disambiguation(context)
        raise InvalidInputError(
            "context: expected an InitialContext, StepContext or DisambiguationContext, "
            f"got {type(context).__name__}"
        )

    def render_reask(self, prompt: Prompt, raw_reply: str, error: DecisionParseError) -> Prompt:
        """``prompt`` followed by the model's reply and a correction listing the problems.

        ``prompt`` itself is not changed (prompts are immutable).
        """
        _check(prompt, Prompt, "the prompt")
        _check(raw_reply, str, "the raw reply")
        _check(error, DecisionParseError, "the parse error")
        blocks = self._blocks("reask.j2", {"problems": list(error.problems)})
        correction = blocks.get("user", "")
        if not correction:
            raise TemplateError("reask.j2", "expected a non-empty {% block user %}")
        return prompt.appended(
            Message("assistant", (TextPart(raw_reply),)),
            Message("user", (TextPart(correction),)),
        )


@functools.lru_cache(maxsize=1)
def _default_library() -> PromptLibrary:
    return PromptLibrary()


def reask(prompt: Prompt, raw_reply: str, error: DecisionParseError) -> Prompt:
    """A new prompt: ``prompt``, the model's unusable reply, and a message listing the problems.

    Uses the package's ``reask.j2``; ``PromptLibrary.render_reask`` does the
    same with a user's templates. The original prompt is unchanged.
    """
    return _default_library().render_reask(prompt, raw_reply, error)
