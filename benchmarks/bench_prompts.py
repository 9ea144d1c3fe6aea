"""Microbenchmarks of prompt rendering and reply parsing: medians over repeats.

Run with ``nox -s bench`` (or ``python benchmarks/bench_prompts.py`` with the
package installed). Uses the golden-test contexts (a real R2R-CE instruction,
three 224x224 frontal images, the full carried history).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
import fastsmartway as fsw
import prompt_fixtures as fx
from _timing import median_seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=15)
    args = parser.parse_args()
    library = fsw.PromptLibrary()
    obs = fx.frontal_observation()
    big = tuple(
        np.random.default_rng(i).integers(0, 256, (224, 224, 3), dtype=np.uint8) for i in range(3)
    )
    frontal = fsw.render.Observation(big, obs.labels, obs.tags, obs.sentences)
    context = fsw.render.StepContext(
        instruction=fx.INSTRUCTIONS[7],
        observation=frontal,
        history=fx.HISTORY,
        observed_objects=("pool", "bar"),
        previous_selected_image=2,
        previous_thought="Keep going.",
        previous_prediction="The bar ahead.",
        step_index=3,
    )
    panorama = fx.initial_context(True, True)
    reply = json.dumps(
        {
            "Thought": "The bar is ahead, between the stools; the path is clear for 2.3 meters.",
            "Prediction": "Stools and the corner of the bar.",
            "Selected Image": 2,
            "Action Option": "B",
            "Degree": 30,
            "Safe Distance": 1.5,
            "Confuse": False,
            "Updated History": fx.HISTORY.to_json_dict(),
        }
    )
    fenced = "Here is my decision:\n```json\n" + reply + "\n```"
    library.render_step(context)
    cases = [
        (
            "render_step (3 x 224x224 images, full history)",
            lambda: library.render_step(context),
            2000,
        ),
        ("render_initial (12 images)", lambda: library.render_initial(panorama), 1000),
        ("parse_step (plain JSON)", lambda: fsw.decisions.parse_step(reply), 5000),
        ("parse_step (fenced, with prose)", lambda: fsw.decisions.parse_step(fenced), 5000),
        (
            "Prompt.fingerprint (3 x 224x224 images)",
            lambda: library.render_step(context).fingerprint(),
            500,
        ),
    ]
    print(f"python {sys.version.split()[0]}, repeat={args.repeat}\n")
    print("| operation | median |")
    print("|---|---|")
    for name, fn, number in cases:
        print(f"| {name} | {median_seconds(fn, args.repeat, number) * 1e6:,.1f} µs |")


if __name__ == "__main__":
    main()
