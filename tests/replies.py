"""Valid reply texts for scripted MLLMs, built from the keys of docs/design.md ("Replies")."""

from __future__ import annotations

import json

PROGRESS = [
    {"Subgoal": "Walk into the kitchen", "Status": "In Progress"},
    {"Subgoal": "Stop by the sink", "Status": "Not Started"},
]
HISTORY = {
    "Trajectory Summary": "Left the hallway toward the kitchen.",
    "Instruction Progress": PROGRESS,
}


def initial(image: int = 1, safe: float = 2.0) -> str:
    return json.dumps(
        {
            "Thought": f"The kitchen is in image {image}.",
            "Selected Image": image,
            "Safe Distance": safe,
            "Trajectory Summary": "In a hallway.",
            "Instruction Progress": PROGRESS,
        }
    )


def step(
    option: str = "A",
    image: int = 2,
    safe: float = 1.0,
    degree: int | None = None,
    *,
    fpbr: bool = True,
    disambiguation: bool = True,
    confuse: bool = False,
    thought: str = "Keep going toward the kitchen.",
) -> str:
    reply = {"Thought": thought}
    if fpbr:
        reply["Prediction"] = "The kitchen counter ahead."
    reply.update(
        {"Selected Image": image, "Action Option": option, "Degree": degree, "Safe Distance": safe}
    )
    if disambiguation:
        reply["Confuse"] = confuse
    reply["Updated History"] = HISTORY
    return json.dumps(reply)


def disambiguation(image: int = 3, safe: float = 1.5) -> str:
    return json.dumps(
        {
            "Thought": "Re-orient toward the kitchen.",
            "Selected Image": image,
            "Safe Distance": safe,
            "Updated History": HISTORY,
        }
    )
