"""``fastsmartway demo``: one procedural episode, printed step by step, with its trace and map."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..factory import NavigatorFactory
from .common import (
    CommandError,
    agent_config,
    agent_flags,
    choose_mllm,
    image_flags,
    mllm_flags,
    out_folder,
    print_step,
    tagger_flags,
    tagging_choice,
)

__all__ = ["demo_parser", "run_demo"]


def demo_parser(commands: Any) -> None:
    demo = commands.add_parser("demo", help="run one procedural episode and draw its map")
    demo.add_argument("--seed", type=int, default=0, help="scene and episode seed (default 0)")
    demo.add_argument(
        "--out", default="fastsmartway-demo", help="output folder (default fastsmartway-demo)"
    )
    mllm_flags(demo)
    tagger_flags(demo)
    image_flags(demo, True)
    agent_flags(demo)


def run_demo(args: argparse.Namespace) -> int:
    from .._warmup import warmup
    from ..eval.outcomes import infrastructure_failure
    from ..eval.runner import EpisodeWalk, score_episode
    from ..eval.scoring import Scoring
    from ..navigator import Navigator
    from ..sim import ProceduralEnvironment, generate_episode, generate_scene

    config = agent_config(args)  # bad settings fail before anything is printed or written
    out = out_folder(args.out)
    choice, openai = choose_mllm(args)
    out.mkdir(parents=True, exist_ok=True)
    scene = generate_scene(args.seed)
    episode = generate_episode(scene, args.seed)
    env = ProceduralEnvironment()
    env.reset(episode)
    navigator: Navigator = NavigatorFactory(
        choice, config, openai, *tagging_choice(args), keep_images=args.images
    )(env)
    print(
        f"Episode {episode.episode_id} ({len(scene.rooms)} rooms, {episode.geodesic_distance:.1f} m to the goal)"
    )
    print(f"Instruction: {episode.instruction}")
    print(
        f"MLLM: {type(navigator.mllm).__name__}; FPBR {'on' if config.fpbr else 'off'}, "
        f"Disambiguation {'on' if config.disambiguation else 'off'}, streaming "
        f"{'on' if getattr(navigator.mllm, 'streaming', False) else 'off'}\n"
    )
    warmup(config.describer)  # so that the timings printed below are not the JIT compile
    trace = out / "trace.jsonl"
    trace.unlink(missing_ok=True)  # the demo replaces its own previous output (docs/simulator.md)
    # the evaluation's own walk (positions after each step, then the dense path) and scoring,
    # under its default rule (VLN-CE's)
    walk = EpisodeWalk(env, navigator, str(episode.episode_id), None, None)
    result = walk.run(episode, trace, on_step=print_step)
    positions, endpoints = walk.positions, walk.endpoints
    m = score_episode(episode, env, positions, result.stop_called, Scoring.make("vlnce"),
                      endpoints)  # fmt: skip
    print(
        f"\nDone: {result.done_reason}. NE {m['navigation_error']:.2f} m, SR {m['success']:.0f}, "
        f"SPL {m['spl']:.2f}, nDTW {m['ndtw']:.2f}, TL {m['path_length']:.2f} m, "
        f"OSR {m['oracle_success']:.0f}"
    )
    _demo_pictures(out, scene, episode, (positions, endpoints), m, result)
    failed = infrastructure_failure(result)  # who ended it: the record says, by type
    if failed is not None:
        raise CommandError(f"the episode ended on an infrastructure failure: {failed[1]}")
    return 0


def _demo_pictures(out: Path, scene: Any, episode: Any, paths: Any, m: Any, result: Any) -> None:
    """The demo's map.png (titled with the outcome), its scene.json and the episode's map file
    (the episode page's maps: the floor plan from scene.json, the paths from the map file);
    ``paths``: the dense path, and the position after reset and after each step."""
    positions, endpoints = paths
    from ..episode import habitat_to_world
    from ..sim import draw_map
    from ..topdown import EpisodeMap, write_episode_map

    agent = [habitat_to_world(p)[:2] for p in positions]
    outcome = "success" if m["success"] else "failure"
    title = (f"Episode {episode.episode_id}: {outcome} ({result.done_reason}); NE "
             f"{m['navigation_error']:.2f} m, {len(result.records)} steps")  # fmt: skip
    draw_map(scene, out / "map.png", episode=episode, agent_path=agent, title=title)
    (out / "scene.json").write_text(scene.to_json())
    why = "the built-in simulator's scene is drawn from scene.json"
    write_episode_map(
        out / "trace.map.npz", EpisodeMap.of(episode, positions, None, why, endpoints)
    )
    print(f"Wrote {out / 'trace.jsonl'}, {out / 'map.png'}, {out / 'scene.json'} and "
          f"{out / 'trace.map.npz'}")  # fmt: skip
