"""Offline token counts: the real o200k tokenizer (bpe-openai), image tokens by detail, the CLI."""

from __future__ import annotations

import subprocess
import sys

import pytest

import prompt_fixtures as fx
from fastsmartway import InvalidInputError, PromptLibrary
from fastsmartway.tokens import (
    count_prompt_tokens,
    count_text_tokens,
    image_tokens,
    shared_prefix_tokens,
)


def test_text_tokens_are_o200k():
    """Known o200k counts: 'hello world' is 2 tokens; counts grow with text."""
    assert count_text_tokens("hello world") == 2
    assert count_text_tokens("") == 0
    assert count_text_tokens("If you go forward, obstacle appears at 2.3 meters.") > 8


@pytest.mark.parametrize(
    ("size", "detail", "tokens"),
    [((224, 224), "low", 85), ((224, 224), "high", 85 + 170), ((1024, 1024), "high", 85 + 170 * 4),
     ((2048, 4096), "high", 85 + 170 * 6), ((4096, 4096), "auto", 85 + 170 * 4)],
)  # fmt: skip
def test_image_tokens_follow_the_published_rule(size, detail, tokens):
    """85 at low detail; 85 + 170 per 512 px tile after scaling to 2048 then 768 at high."""
    assert image_tokens(*size, detail=detail) == tokens


def test_prompt_tokens_by_message_and_section():
    """A step prompt: system and user counted, three images at 85, sections add up to the text."""
    prompt = PromptLibrary().render_step(fx.step_context(**fx.ABLATIONS["both"]))
    counted = count_prompt_tokens(prompt)
    assert counted.images == 3 * 85
    text = sum(t for _, t, _ in counted.messages)
    assert counted.total == text + counted.images + counted.formatting
    assert counted.sections["system"] == counted.messages[0][1]
    assert counted.sections["sentences"] > 0
    assert counted.sections["history"] > 0
    # lines are counted one by one, so the sections may differ from the whole by a few merges
    assert abs(sum(counted.sections.values()) - text) <= 0.05 * text


def test_shared_prefix_is_longer_in_the_cache_friendly_order():
    """The prefix two steps of an episode share: >= 1,024 tokens cache-friendly, < 1,024 paper."""
    import dataclasses

    base = fx.step_context(**fx.ABLATIONS["both"])
    later = dataclasses.replace(base, step_index=9, previous_thought="Something else.")
    paper = [PromptLibrary().render_step(c) for c in (base, later)]
    cached = [PromptLibrary(order="cache_friendly").render_step(c) for c in (base, later)]
    assert shared_prefix_tokens(paper) < 1024
    assert shared_prefix_tokens(cached) >= 1024


def test_bad_input_is_typed():
    """Non-text, bad sizes and details are InvalidInputError."""
    with pytest.raises(InvalidInputError, match="text"):
        count_text_tokens(5)
    with pytest.raises(InvalidInputError, match="detail"):
        image_tokens(10, 10, detail="medium")
    with pytest.raises(InvalidInputError, match="prompt"):
        count_prompt_tokens("hello")


def test_prompt_tokens_on_the_command_line():
    """`fastsmartway prompt --tokens` prints per-message and per-section counts."""
    done = subprocess.run([sys.executable, "-m", "fastsmartway.cli", "prompt", "--tokens"],
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "system" in done.stdout
    assert "sentences" in done.stdout
    assert "images in all 255" in done.stdout
