"""``fastsmartway prompt``: a rendered prompt, and its token count."""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any

from .common import agent_config, agent_flags

__all__ = ["prompt_parser", "run_prompt"]


def prompt_parser(commands: Any) -> None:
    pr = commands.add_parser(
        "prompt", help="print the prompt of a phase for a procedural start state"
    )
    pr.add_argument("--phase", choices=("initial", "step", "disambiguation"), default="step")
    pr.add_argument("--seed", type=int, default=0, help="scene and episode seed (default 0)")
    pr.add_argument(
        "--templates", help="a folder of your own templates (same names) to render instead"
    )
    pr.add_argument(
        "--tokens",
        action="store_true",
        help="print input tokens per message and section instead of the prompt "
        "(o200k, offline: pip install 'fastsmartway[tokens]')",
    )
    pr.add_argument(
        "--detail", choices=("low", "high", "auto"), default="low", help="image detail for --tokens"
    )
    pr.add_argument(
        "--order", choices=("paper", "cache_friendly"), default="paper", help="prompt order"
    )
    agent_flags(pr)


def _prompt_start(args: argparse.Namespace, config: Any) -> tuple[Any, Any, Any]:
    """The procedural start state of the asked phase: episode, observation and agent state."""

    from ..agent import State
    from ..decisions import Subgoal, UpdatedHistory
    from ..describe import describe_frontal, describe_panorama
    from ..phases import PHASES, Phase, phase_named
    from ..render import Observation
    from ..sim import GroundTruthTagger, Simulator, generate_episode, generate_scene

    scene = generate_scene(args.seed)
    episode = generate_episode(scene, args.seed)
    world = Simulator(scene)
    world.reset(episode)
    spec = PHASES[phase_named(args.phase)]
    views = world.observe(config.panorama_yaws_deg if spec.panorama else config.frontal_yaws_deg)
    description = (describe_panorama if spec.panorama else describe_frontal)(views)
    images = [v.rgb for v in views if v.rgb is not None]
    observation = Observation.from_views(views, description, GroundTruthTagger(world).tag(images))
    history = UpdatedHistory(
        trajectory_summary="Just started.",
        instruction_progress=tuple(
            Subgoal(
                subgoal=s.strip().rstrip("."), status="In Progress" if i == 0 else "Not Started"
            )
            for i, s in enumerate(episode.instruction.rstrip(".").split(". "))
        ),
    )
    state = State(phase=spec.phase)
    if spec.phase is not Phase.INITIAL:
        state = dataclasses.replace(state, decisions=1, history=history)
    return episode, observation, state


def run_prompt(args: argparse.Namespace) -> int:
    from ..agent import prompt_context
    from ..render import PromptLibrary

    config = agent_config(args)
    library = PromptLibrary(template_dir=args.templates, order=args.order)
    episode, observation, state = _prompt_start(args, config)
    # the navigator's own context builder: the reply and motion profiles shape the prompt
    prompt = library.render(prompt_context(episode.instruction, observation, state, config))
    if args.tokens:
        from ..tokens import count_prompt_tokens

        counted = count_prompt_tokens(prompt, detail=args.detail)
        print(f"Input tokens ({args.phase} prompt, o200k, images at detail {args.detail}):")
        for role, text_tokens, image_count in counted.messages:
            print(f"  {role:<9} text {text_tokens:>5}  images {image_count:>5}")
        print("  by section:")
        for name, value in counted.sections.items():
            print(f"    {name:<13} {value:>5}")
        print(f"  images in all {counted.images}, chat formatting {counted.formatting}")
        print(f"  total {counted.total}")
        return 0
    print(prompt.dump(), end="")
    return 0
