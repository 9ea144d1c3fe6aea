"""Rendering: golden prompts for every phase and ablation, strictness, user templates, purity."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

import prompt_fixtures as fx
from fastsmartway import (
    DecisionParseError,
    ImagePart,
    InvalidInputError,
    Message,
    Prompt,
    PromptLibrary,
    TemplateError,
    TextPart,
)
from fastsmartway.render import InitialContext, Observation, StepContext, TaggingContext, reask

GOLDEN = Path(__file__).resolve().parent / "golden"
UPDATE = os.environ.get("FASTSMARTWAY_UPDATE_GOLDENS") == "1"
LIBRARY = PromptLibrary()

RENDERERS = {
    "initial": (fx.initial_context, LIBRARY.render_initial),
    "step": (fx.step_context, LIBRARY.render_step),
    "disambiguation": (fx.disambiguation_context, LIBRARY.render_disambiguation),
}


def check_golden(name: str, text: str) -> None:
    path = GOLDEN / f"{name}.txt"
    if UPDATE:
        path.write_text(text)
    assert path.exists(), (
        f"golden {path.name} missing; run with FASTSMARTWAY_UPDATE_GOLDENS=1 and review the diff"
    )
    assert text == path.read_text(), f"{path.name} changed; review and regenerate if intended"


@pytest.mark.parametrize("ablation", list(fx.ABLATIONS))
@pytest.mark.parametrize("phase", list(RENDERERS))
def test_rendered_prompt_matches_golden(phase, ablation):
    """Each phase under each of the paper's ablation settings renders exactly the stored text."""
    make, render = RENDERERS[phase]
    check_golden(f"{phase}_{ablation}", render(make(**fx.ABLATIONS[ablation])).dump())


def test_tagging_and_reask_match_golden():
    """The tagging prompt and a re-ask render exactly the stored text."""
    images = tuple(fx.image(i) for i in range(3))
    check_golden("tagging", LIBRARY.render_tagging(TaggingContext(images, max_tags=8)).dump())
    prompt = LIBRARY.render_step(fx.step_context(True, True))
    error = DecisionParseError(
        "{}", ["Thought: missing", "Degree: option B needs a Degree in (0, 180], got null"]
    )
    check_golden("reask", reask(prompt, '{"Action Option": "B"}', error).dump())


@pytest.mark.parametrize("phase", list(RENDERERS))
def test_switches_off_leave_no_trace_of_fpbr_or_confuse(phase):
    """With FPBR and Disambiguation off, neither the prompt text nor its JSON asks for them."""
    make, render = RENDERERS[phase]
    text = render(make(fpbr=False, disambiguation=False)).dump().lower()
    for word in ("prediction", "predict", "confuse", "future", "uncertain", "past recall"):
        if phase == "disambiguation" and word == "uncertain":
            continue  # the disambiguation prompt itself exists only when the switch was on before
        assert word not in text, word
    both = render(make(fpbr=True, disambiguation=True)).dump()
    if phase == "step":
        assert '"Prediction"' in both
        assert '"Confuse"' in both
        assert "Previous Prediction:" in both


def test_disambiguation_only_mentions_confuse_but_not_prediction():
    """The 'disambiguation only' ablation asks for Confuse and never for a Prediction."""
    text = LIBRARY.render_step(fx.step_context(False, True)).dump()
    assert '"Confuse"' in text
    assert "Prediction" not in text


def test_images_are_parts_each_preceded_by_its_label():
    """Every image is an ImagePart right after a TextPart 'Image i (label):', in order, once."""
    for prompt in (
        LIBRARY.render_step(fx.step_context(True, True)),
        LIBRARY.render_initial(fx.initial_context(True, True)),
    ):
        user = prompt.messages[-1]
        seen = []
        for before, part in zip(user.parts, user.parts[1:], strict=False):
            if isinstance(part, ImagePart):
                assert isinstance(before, TextPart)
                assert before.text == f"{part.label}:"
                seen.append(part.label)
        n = prompt.image_count
        assert len(seen) == n
        assert [label.split(" (")[0] for label in seen] == [f"Image {i}" for i in range(1, n + 1)]
    step = LIBRARY.render_step(fx.step_context(True, True))
    assert [p.label for p in step.messages[-1].images] == [
        "Image 1 (turn left 30 degrees)",
        "Image 2 (go forward)",
        "Image 3 (turn right 30 degrees)",
    ]


def test_rendering_is_pure_and_deterministic():
    """The same context renders equal prompts with equal fingerprints; images are not copied or changed."""
    context = fx.step_context(True, True)
    before = [np.array(i) for i in context.observation.images]
    a, b = LIBRARY.render_step(context), PromptLibrary().render_step(context)
    assert a == b
    assert a.fingerprint() == b.fingerprint()
    for original, now in zip(before, context.observation.images, strict=True):
        np.testing.assert_array_equal(original, now)
    other = fx.step_context(False, False)
    assert LIBRARY.render_step(other).fingerprint() != a.fingerprint()


def test_jpeg_bytes_pass_through_untouched():
    """Already-encoded JPEG bytes stay the same bytes in the prompt."""
    jpeg = b"\xff\xd8\xff\xe0fake-jpeg-payload"
    observation = fx.frontal_observation()
    observation = Observation(
        (jpeg, jpeg, jpeg), observation.labels, observation.tags, observation.sentences
    )
    prompt = LIBRARY.render_step(StepContext("Walk ahead.", observation))
    assert all(part.image is jpeg or part.image == jpeg for part in prompt.messages[-1].images)


def test_missing_variable_names_template_and_variable(tmp_path):
    """A user template that uses an undefined variable raises TemplateError naming both."""
    (tmp_path / "step.j2").write_text("{% block user %}Go to {{ destination }}{% endblock %}")
    library = PromptLibrary(template_dir=tmp_path)
    with pytest.raises(TemplateError) as caught:
        library.render_step(fx.step_context(True, True))
    assert caught.value.template == "step.j2"
    assert "destination" in str(caught.value)
    assert "step.j2" in str(caught.value)


def test_user_template_dir_overrides_one_template(tmp_path):
    """A user's step.j2 wins; the other templates still come from the package."""
    (tmp_path / "step.j2").write_text(
        "{% block system %}{% include 'task.j2' %}{% endblock %}"
        "{% block user %}MY PROMPT {{ instruction }}\n"
        "{% for item in images %}{{ image(item.index) }}{% endfor %}{% endblock %}"
    )
    library = PromptLibrary(template_dir=tmp_path)
    prompt = library.render_step(fx.step_context(True, True))
    assert prompt.messages[-1].text.startswith("MY PROMPT Go straight past the pool.")
    assert (
        prompt.messages[0].text == LIBRARY.render_step(fx.step_context(True, True)).messages[0].text
    )
    initial = library.render_initial(fx.initial_context(True, True))
    assert initial == LIBRARY.render_initial(fx.initial_context(True, True))


def test_template_that_forgets_an_image_is_an_error(tmp_path):
    """A template that never places an image (or places one twice) raises TemplateError."""
    (tmp_path / "step.j2").write_text("{% block user %}{{ image(1) }}{{ image(2) }}{% endblock %}")
    with pytest.raises(TemplateError, match=r"never placed.*\[3\]"):
        PromptLibrary(template_dir=tmp_path).render_step(fx.step_context(True, True))
    (tmp_path / "step.j2").write_text("{% block user %}{{ image(1) }}{{ image(1) }}{% endblock %}")
    with pytest.raises(TemplateError, match="more than once"):
        PromptLibrary(template_dir=tmp_path).render_step(fx.step_context(True, True))


def test_bad_template_dir_and_bad_contexts_raise_clear_errors(tmp_path):
    """A missing folder, a wrong context type, two frontal images or unknown options are InvalidInputError."""
    with pytest.raises(InvalidInputError, match="template_dir"):
        PromptLibrary(template_dir=tmp_path / "nope")
    with pytest.raises(InvalidInputError, match="StepContext"):
        LIBRARY.render_step(fx.initial_context(True, True))
    obs = fx.frontal_observation()
    two = Observation(obs.images[:2], obs.labels[:2], obs.tags[:2], obs.sentences)
    with pytest.raises(InvalidInputError, match="3 frontal images"):
        LIBRARY.render_step(StepContext("Go.", two))
    with pytest.raises(InvalidInputError, match="options"):
        LIBRARY.render_step(StepContext("Go.", obs, options="AXE"))
    with pytest.raises(InvalidInputError, match="tags"):
        Observation(obs.images, obs.labels, (("a",),), obs.sentences)
    with pytest.raises(InvalidInputError, match="uint8"):
        Observation((np.zeros((4, 4, 3)),), ("go forward",), None, ())


def test_reask_appends_reply_and_problems_without_mutating_the_prompt():
    """reask gives a new prompt (reply + correction listing each problem); the original is unchanged."""
    prompt = LIBRARY.render_step(fx.step_context(True, True))
    snapshot = (prompt.messages, prompt.fingerprint())
    error = DecisionParseError("x", ["Safe Distance: missing", "Foo: unknown key"])
    again = reask(prompt, "not json", error)
    assert (prompt.messages, prompt.fingerprint()) == snapshot
    assert again.messages[: len(prompt)] == prompt.messages
    assert again.messages[-2] == Message("assistant", (TextPart("not json"),))
    correction = again.messages[-1].text
    assert "- Safe Distance: missing" in correction
    assert "- Foo: unknown key" in correction
    assert len(again) == len(prompt) + 2


def test_prompt_types_are_immutable_and_validated():
    """Messages and prompts are frozen; bad roles, parts and images are rejected."""
    prompt = Prompt((Message("user", (TextPart("hi"),)),))
    with pytest.raises(AttributeError):
        prompt.messages = ()
    with pytest.raises(InvalidInputError, match="role"):
        Message("robot", (TextPart("hi"),))
    with pytest.raises(InvalidInputError, match="TextPart or ImagePart"):
        Message("user", ("hi",))
    with pytest.raises(InvalidInputError, match="at least one message"):
        Prompt(())
    with pytest.raises(InvalidInputError, match="JPEG"):
        ImagePart(b"GIF89a", "x")
    assert prompt.char_count == 2
    assert prompt.image_count == 0


def test_initial_context_carries_twelve_images_and_sentences():
    """The initial prompt shows all 12 labelled images, their tags and the 12 sentences."""
    prompt = LIBRARY.render_initial(InitialContext(fx.INSTRUCTIONS[13], fx.panorama_observation()))
    text = prompt.messages[-1].text
    assert prompt.image_count == 12
    assert "Instruction: Walk passed the dining table" in text
    assert "If you turn around, obstacle appears at 0.9 meters." in text
    assert "If you turn left 210 degrees" not in text
    assert "Objects in Image 3: bar, stool, chair" in text
