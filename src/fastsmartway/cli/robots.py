"""``fastsmartway stretch`` and ``habitat-check``: the real robot and the habitat install."""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from typing import Any

from ..factory import ram_tagger
from .common import (
    CommandError,
    agent_config,
    agent_flags,
    choose_mllm,
    habitat_flags,
    image_flags,
    mllm_flags,
    out_folder,
    tagger_flags,
    tagging_choice,
    yaw_list,
)

__all__ = ["robot_parsers", "run_habitat_check", "run_stretch"]


def robot_parsers(commands: Any) -> None:
    hc = commands.add_parser(
        "habitat-check", help="verify the habitat adapter's conventions on your habitat install"
    )
    hc.add_argument("--scenes", required=True, help="VLN-CE's scene folder")
    hc.add_argument(
        "--episodes-file", required=True,
        help="R2R-CE episodes: VLN-CE's val_unseen.json.gz or Open-Nav's OpenNav_100.json.gz "
        "(the first of the 100 evaluation episodes whose scene is under --scenes is checked)",
    )  # fmt: skip
    habitat_flags(hc)

    st = commands.add_parser(
        "stretch", help="run an instruction on a Hello Robot Stretch with its head RealSense"
    )
    st.add_argument("instruction", help="the navigation instruction")
    st.add_argument(
        "--dry-run",
        action="store_true",
        help="observe, describe, prompt and ask; never move the base",
    )
    st.add_argument("--height", type=float, default=1.25, help="camera height above the floor, m")
    st.add_argument("--tilt", type=float, default=0.0, help="head tilt, degrees down")
    st.add_argument("--pan-sign", type=float, default=1.0, choices=(1.0, -1.0),
                    help="+1 when a positive head_pan looks left")  # fmt: skip
    st.add_argument("--out", default="fastsmartway-stretch", help="trace folder")
    st.add_argument("--panorama-yaws", type=yaw_list, default=None, metavar="DEG,DEG,...",
                    help="the panorama's yaws, degrees CCW (default: 0,30,...,330; a dry run "
                    "keeps those the head can pan to and says which it skipped)")  # fmt: skip
    st.add_argument("--fps", type=int, default=15, help="the RealSense streams' frame rate")
    mllm_flags(st)
    tagger_flags(st)
    image_flags(st, False)
    agent_flags(st)


def _robot_mllm(args: argparse.Namespace) -> dict[str, Any]:
    """The client settings of a real robot's MLLM, checked before any hardware is opened."""
    if args.mllm not in ("auto", "openai") or (
        args.mllm == "auto" and not (os.environ.get("FASTSMARTWAY_MODEL") or args.model)
    ):
        raise CommandError(
            "a real robot needs a real MLLM: set FASTSMARTWAY_MODEL (and OPENAI_API_KEY / "
            "OPENAI_BASE_URL) or pass --mllm openai --model NAME"
        )
    args.mllm = "openai"
    return choose_mllm(args)[1]


def _dry_run_panorama(config: Any, robot: Any) -> Any:
    """A dry run never turns the base: its panorama keeps the yaws the head can pan to, and
    says on stderr which it skipped (docs/robots.md)."""
    reachable, skipped = robot.head_reachable(config.panorama_yaws_deg)
    if not reachable:
        raise CommandError(
            f"--dry-run: no panorama yaw of {list(config.panorama_yaws_deg)} is within the "
            f"head's pan range {robot.pan_limits_deg()}"
        )
    if skipped:
        low, high = robot.pan_limits_deg()
        print(
            f"fastsmartway: dry run: the panorama skips yaw(s) {', '.join(f'{y:g}' for y in skipped)} "
            f"(beyond the head's pan range {low:g}..{high:g} degrees; a dry run does not turn the "
            f"base): {len(reachable)} views",
            file=sys.stderr,
        )
    return dataclasses.replace(config, panorama_yaws_deg=tuple(reachable))


def run_stretch(args: argparse.Namespace) -> int:
    from ..client import OpenAIChat
    from ..navigator import Navigator
    from ..robots.realsense import RealSenseCamera
    from ..robots.stretch import StretchRobot, open_stretch

    config = agent_config(args)
    if args.panorama_yaws is not None:
        config = dataclasses.replace(config, panorama_yaws_deg=args.panorama_yaws)
    openai = _robot_mllm(args)  # a configuration error is found before the robot is touched
    tagging, ram = tagging_choice(args)  # and RAM's weights and package
    out = out_folder(args.out)
    camera = RealSenseCamera(height_m=args.height, pitch_deg=args.tilt, fps=args.fps)
    body = open_stretch()  # stretch_body on the robot, or one line saying how to install it
    pipeline = camera.rs.pipeline()
    camera.start(pipeline)  # depth and colour 640x480 at --fps, or one line naming the mode
    try:
        robot = StretchRobot(body, lambda yaw: camera.capture(pipeline, yaw), pan_sign=args.pan_sign,
                             tilt_deg=args.tilt, dry_run=args.dry_run, frame_rate_hz=args.fps)  # fmt: skip
        if args.dry_run:
            config = _dry_run_panorama(config, robot)
        with OpenAIChat.from_env(**openai) as chat:
            tagger: Any = None
            if tagging == "ram":
                assert ram is not None
                tagger = ram_tagger(*ram)
            elif tagging in ("auto", "mllm"):  # the robot asks its model for the tags
                from ..tagger import MLLMTagger

                tagger = MLLMTagger(chat)
            navigator = Navigator(chat, robot, robot, tagger=tagger, config=config, trace_dir=out,
                                  keep_images=args.images)  # fmt: skip
            result = navigator.run(args.instruction)
        for record in result.records:
            t = record.timings
            print(f"[step {record.index}] {record.phase}: perception {t.perception:.2f} s, "
                  f"inference {t.inference:.2f} s, command {record.command}")  # fmt: skip
        print(
            f"Done: {result.done_reason}{' (dry run: the base never moved)' if args.dry_run else ''}"
        )
    finally:
        pipeline.stop()
    return 0


def run_habitat_check(args: argparse.Namespace) -> int:
    from ..errors import FastSmartWayError
    from ..eval.r2r import load_r2r_ce
    from ..habitat import HabitatFactory, opennav100_ids, resolve_scene
    from ..habitat.check import run_checks, table

    episodes = load_r2r_ce(args.episodes_file)
    wanted = set(opennav100_ids())
    ordered = [e for e in episodes if str(e.episode_id) in wanted] or episodes
    for episode in ordered:
        try:
            resolve_scene(args.scenes, episode.scene_id)
        except FastSmartWayError:
            continue
        break
    else:
        raise CommandError(f"--scenes {args.scenes}: none of the episodes' scenes is there")
    env = HabitatFactory(args.scenes, python=args.habitat_python, backend=args.habitat_backend)()
    try:
        checks = run_checks(env, episode)
    finally:
        env.backend.close()
    print(table(checks, f"{episode.scene_id} (episode {episode.episode_id})"), end="")
    return 0 if all(c.ok for c in checks) else 1
