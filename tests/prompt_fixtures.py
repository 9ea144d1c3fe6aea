"""Fixed prompt contexts built from real R2R-CE instructions (tests/data/instructions.json)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from fastsmartway.decisions import Subgoal, UpdatedHistory
from fastsmartway.describe import direction_label, spatial_sentence
from fastsmartway.render import DisambiguationContext, InitialContext, Observation, StepContext

DATA = Path(__file__).resolve().parent / "data"
INSTRUCTIONS = {
    item["episode_id"]: item["instruction_text"]
    for item in json.loads((DATA / "instructions.json").read_text())["instructions"]
}

ABLATIONS = {
    "neither": {"fpbr": False, "disambiguation": False},
    "disambiguation_only": {"fpbr": False, "disambiguation": True},
    "both": {"fpbr": True, "disambiguation": True},
}


def image(seed: int, size: int = 8) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (size, size, 3), dtype=np.uint8)


PANORAMA_DISTANCES = (3.21, 0.42, 1.87, 10.0, 6.4, 2.5, 0.9, None, 4.05, 3.3, 1.2, 7.75)
PANORAMA_TAGS = (
    ("pool", "lounge chair"),
    ("wall",),
    ("bar", "stool", "chair"),
    ("window", "sofa"),
    (),
    ("door",),
    ("plant", "wall"),
    (),
    ("table", "chair"),
    ("bar", "shelf"),
    ("pillar",),
    ("pool", "umbrella"),
)


def panorama_observation() -> Observation:
    yaws = [30.0 * i for i in range(12)]
    sentences = tuple(
        spatial_sentence(direction_label(yaw), d)[1]
        for yaw, d in zip(yaws, PANORAMA_DISTANCES, strict=True)
    )
    return Observation(
        images=tuple(image(i) for i in range(12)),
        labels=tuple(direction_label(yaw) for yaw in yaws),
        tags=PANORAMA_TAGS,
        sentences=sentences,
    )


def frontal_observation() -> Observation:
    bins = (60.0, 30.0, 0.0, -30.0, -60.0)
    distances = (0.31, 2.26, 4.6, 1.04, None)
    return Observation(
        images=(image(100), image(101), image(102)),
        labels=("turn left 30 degrees", "go forward", "turn right 30 degrees"),
        tags=(("bar", "stool"), ("bar", "chair", "pool"), ("pool",)),
        sentences=tuple(
            spatial_sentence(direction_label(y), d)[1] for y, d in zip(bins, distances, strict=True)
        ),
    )


HISTORY = UpdatedHistory(
    trajectory_summary="Started beside the pool and walked straight along it toward the bar.",
    instruction_progress=(
        Subgoal(subgoal="Go straight past the pool", status="Completed"),
        Subgoal(subgoal="Walk between the bar and chairs", status="In Progress"),
        Subgoal(subgoal="Stop at the corner of the bar", status="Not Started"),
    ),
)


def initial_context(fpbr: bool, disambiguation: bool) -> InitialContext:
    return InitialContext(
        INSTRUCTIONS[7], panorama_observation(), fpbr=fpbr, disambiguation=disambiguation
    )


def step_context(fpbr: bool, disambiguation: bool) -> StepContext:
    return StepContext(
        instruction=INSTRUCTIONS[7],
        observation=frontal_observation(),
        history=HISTORY,
        observed_objects=("pool", "lounge chair", "bar", "stool"),
        previous_selected_image=2,
        previous_thought="The bar is ahead past the pool, so I keep going straight.",
        previous_prediction="The bar with stools and chairs in front of it, straight ahead.",
        step_index=3,
        fpbr=fpbr,
        disambiguation=disambiguation,
    )


def disambiguation_context(fpbr: bool, disambiguation: bool) -> DisambiguationContext:
    return DisambiguationContext(
        INSTRUCTIONS[7],
        panorama_observation(),
        history=HISTORY,
        fpbr=fpbr,
        disambiguation=disambiguation,
    )
