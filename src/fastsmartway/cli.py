"""The ``fastsmartway`` command: demo, eval, describe, prompt.

Errors are one line on stderr and exit status 2; ``--help`` works for every command.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import json
import math
import os
import sys
import weakref
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class CommandError(Exception):
    """A user-facing command-line error (printed as one line)."""


def _agent_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--no-fpbr", action="store_true", help="switch Future-Past Bidirectional Reasoning off"
    )
    parser.add_argument(
        "--fpbr", choices=("carried", "paper"), default=None,
        help="FPBR's form: carried (a Prediction key, shown at the next step) or paper (the "
        "paper's prompt: its reasoning steps only); default paper with --dataset r2r-ce",
    )  # fmt: skip
    parser.add_argument(
        "--no-disambiguation", action="store_true", help="switch the Disambiguation module off"
    )
    parser.add_argument(
        "--max-steps", type=int, default=20, help="decisions per episode (default 20)"
    )
    parser.add_argument(
        "--profile",
        choices=("safe", "paper"),
        default=None,
        help="motion profile: safe (clamped; the default) or paper (as answered; simulators "
        "only; the default of --dataset r2r-ce, which reproduces the paper)",
    )
    parser.add_argument(
        "--reply",
        choices=("paper", "lean"),
        default="paper",
        help="reply profile: the paper's (default) or lean (shorter replies, same keys)",
    )


def _habitat_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--habitat-python", help="run habitat under this interpreter (e.g. VLN-CE's python3.8)"
    )
    parser.add_argument(
        "--habitat-backend", help=argparse.SUPPRESS
    )  # module:Class a bridge serves instead of habitat-sim (the tests' stand-in)
    parser.add_argument(
        "--forward-remainder", choices=("floor", "execute"), default="floor",
        help="a Safe Distance not a multiple of 0.25 m: floor it (Open-Nav's high-to-low "
        "action, default) or execute the rest as one shorter step",
    )  # fmt: skip


def _image_flags(parser: argparse.ArgumentParser, default: bool) -> None:
    parser.add_argument(
        "--images", action=argparse.BooleanOptionalAction, default=default,
        help="keep each prompt image (JPEG) beside the trace, for fastsmartway view "
        f"(default {'on' if default else 'off'})",
    )  # fmt: skip


def _tagger_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--tagger", choices=("auto", "none", "mllm", "ram"), default="auto",
        help="object tags: auto (the built-in simulator's ground truth; the MLLM elsewhere when "
        "a real one answers), none, mllm (one more call per step), or ram (Recognize "
        "Anything, the paper's; needs --ram-weights)",
    )  # fmt: skip
    parser.add_argument("--ram-weights", help="with --tagger ram: RAM or RAM++ weights (.pth)")
    parser.add_argument("--ram-variant", choices=("ram_plus", "ram"), default="ram_plus",
                        help="with --tagger ram: the model the weights are for")  # fmt: skip


def _mllm_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--mllm",
        choices=("auto", "oracle", "random", "openai"),
        default="auto",
        help="auto: a real model if FASTSMARTWAY_MODEL is set, else the oracle (default)",
    )
    parser.add_argument("--model", help="model name for --mllm openai (else FASTSMARTWAY_MODEL)")
    parser.add_argument(
        "--stream", action=argparse.BooleanOptionalAction, default=None,
        help="stream replies and act as soon as the action is whole (else FASTSMARTWAY_STREAM; "
        "default: on for stretch, off for demo and eval)",
    )  # fmt: skip
    parser.add_argument("--base-url", help="API base URL for --mllm openai (else OPENAI_BASE_URL)")
    parser.add_argument(
        "--response-format",
        choices=("json_schema", "json_object", "none"),
        help="structured output mode",
    )


def _demo_parser(commands: Any) -> None:
    demo = commands.add_parser("demo", help="run one procedural episode and draw its map")
    demo.add_argument("--seed", type=int, default=0, help="scene and episode seed (default 0)")
    demo.add_argument(
        "--out", default="fastsmartway-demo", help="output folder (default fastsmartway-demo)"
    )
    _mllm_flags(demo)
    _tagger_flags(demo)
    _image_flags(demo, True)
    _agent_flags(demo)


def _eval_parser(commands: Any) -> None:
    ev = commands.add_parser("eval", help="evaluate on N procedural episodes")
    ev.add_argument(
        "--episodes", type=int, help="number of episodes (default 20 procedural; all of R2R-CE)"
    )
    ev.add_argument("--seed", type=int, default=0, help="first scene seed (default 0)")
    ev.add_argument(
        "--runs", type=int, default=1, help="repeated runs of every episode (default 1)"
    )
    ev.add_argument("--workers", type=int, default=2, help="concurrent episodes (default 2)")
    ev.add_argument(
        "--out", default="fastsmartway-eval", help="output folder (default fastsmartway-eval)"
    )
    ev.add_argument("--no-progress", action="store_true", help="no progress bar")
    ev.add_argument(
        "--dataset",
        choices=("procedural", "r2r-ce"),
        default="procedural",
        help="procedural episodes (default) or R2R-CE in habitat (with --episodes-file, --scenes)",
    )
    ev.add_argument("--episodes-file", help="R2R-CE episodes, VLN-CE's {split}.json[.gz]")
    ev.add_argument("--gt-file", help="R2R-CE ground truth, {split}_gt.json[.gz]")
    ev.add_argument("--scenes", help="VLN-CE's scene folder (mp3d/<scene>/<scene>.glb, .navmesh)")
    ev.add_argument(
        "--subset",
        choices=("all", "opennav100"),
        default="all",
        help="opennav100: the 100 val-unseen episodes the paper evaluates on",
    )
    _habitat_flags(ev)
    ev.add_argument(
        "--protocol",
        choices=("vlnce", "smartway", "opennav", "real_robot"),
        default="vlnce",
        help="success rule (default vlnce: stop called and NE < 3 m)",
    )
    ev.add_argument(
        "--dtw", choices=("exact", "fastdtw"), default=None,
        help="DTW for nDTW (default: fastdtw, VLN-CE's, with --dataset r2r-ce; else exact)",
    )  # fmt: skip
    ev.add_argument(
        "--max-cost-usd", type=float, help="stop launching episodes once this much was spent"
    )
    ev.add_argument(
        "--fresh",
        action="store_true",
        help="start the results file over (by default a run resumes one with equal settings)",
    )
    _eval_trust_flags(ev)
    _mllm_flags(ev)
    _tagger_flags(ev)
    _image_flags(ev, True)
    ev.add_argument(
        "--order", choices=("paper", "cache_friendly"), default="paper",
        help="prompt order: the paper's, or the static instructions first (a longer prefix "
        "the server can cache; docs/latency.md)",
    )  # fmt: skip
    _agent_flags(ev)


def _eval_trust_flags(ev: argparse.ArgumentParser) -> None:
    ev.add_argument(
        "--count-errors-as-failures",
        action="store_true",
        help="headline SR counts runs that ended on an infrastructure error as failures "
        "(both figures are in the report)",
    )
    ev.add_argument("--no-traces", action="store_true", help="write no per-episode traces")
    ev.add_argument(
        "--estimate", action="store_true",
        help="print what the run would cost (tokens and dollars per step, episode and run, "
        "with and without caching, per reply profile); no model is called",
    )  # fmt: skip
    ev.add_argument(
        "--no-preflight",
        action="store_true",
        help="skip the check of the MLLM server before the run",
    )
    ev.add_argument("--price-in", type=float, help="input price of the model, USD per 1M tokens")
    ev.add_argument("--price-out", type=float, help="output price of the model, USD per 1M tokens")
    ev.add_argument(
        "--price-file", help="JSON {model: {input, output, cached_input}}, USD per 1M tokens"
    )
    offline = ev.add_mutually_exclusive_group()
    offline.add_argument(
        "--rescore", metavar="DIR",
        help="rebuild the report of the eval in DIR under --protocol/--dtw; no model is asked",
    )  # fmt: skip
    offline.add_argument(
        "--replay", metavar="DIR",
        help="run the eval in DIR again from its traces' replies and compare the rows",
    )  # fmt: skip


def _describe_parser(commands: Any) -> None:
    de = commands.add_parser(
        "describe", help="spatial sentences from depth images (.npy or 16-bit .png)"
    )
    de.add_argument(
        "depth", nargs="*", help="depth images: .npy (metres) or 16-bit .png (with --depth-scale)"
    )
    de.add_argument("--bag", help="a rosbag2 folder or .mcap file to replay instead of images")
    de.add_argument("--depth-topic", help="with --bag: the sensor_msgs/Image depth topic")
    de.add_argument("--info-topic", help="with --bag: the sensor_msgs/CameraInfo topic")
    de.add_argument("--plot", help="with --bag: draw the five distances over time into this PNG")
    de.add_argument(
        "--yaw",
        type=float,
        action="append",
        help="yaw of each image, degrees CCW (repeat per image)",
    )
    de.add_argument(
        "--hfov", type=float, default=90.0, help="horizontal field of view, degrees (default 90)"
    )
    de.add_argument(
        "--depth-scale", type=float, help="metres per stored unit (0.001 for millimetre PNGs)"
    )
    de.add_argument(
        "--height", type=float, default=1.25, help="camera height above the floor, m (default 1.25)"
    )
    de.add_argument(
        "--pitch", type=float, default=0.0, help="camera pitch, degrees down (default 0)"
    )
    de.add_argument(
        "--panorama",
        action="store_true",
        help="one sentence per image instead of the five frontal ones",
    )


def _prompt_parser(commands: Any) -> None:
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
    _agent_flags(pr)


def _robot_parsers(commands: Any) -> None:
    hc = commands.add_parser(
        "habitat-check", help="verify the habitat adapter's conventions on your habitat install"
    )
    hc.add_argument("--scenes", required=True, help="VLN-CE's scene folder")
    hc.add_argument("--episodes-file", help="R2R-CE episodes (default: the 100 shipped ids' file)")
    _habitat_flags(hc)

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
    st.add_argument("--panorama-yaws", type=_yaw_list, default=None, metavar="DEG,DEG,...",
                    help="the panorama's yaws, degrees CCW (default: 0,30,...,330; a dry run "
                    "keeps those the head can pan to and says which it skipped)")  # fmt: skip
    st.add_argument("--fps", type=int, default=15, help="the RealSense streams' frame rate")
    vw = commands.add_parser("view", help="write one episode's trace as a self-contained web page")
    vw.add_argument("trace", help="a trace (.jsonl) written by demo, eval or stretch")
    vw.add_argument("-o", "--out", help="the page (default: the trace's name with .html)")
    _mllm_flags(st)
    _tagger_flags(st)
    _image_flags(st, False)
    _agent_flags(st)


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="fastsmartway",
        description="Fast-SmartWay: zero-shot VLN from three frontal RGB-D views.",
    )
    from ._version import __version__

    parser.add_argument("--version", action="version", version=f"fastsmartway {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for add in (_demo_parser, _eval_parser, _describe_parser, _prompt_parser, _robot_parsers):
        add(commands)
    commands.add_parser(
        "warmup",
        help="compile every numba kernel once into numba's cache (for images, CI, worker pools)",
    )
    return parser


def _view(args: argparse.Namespace) -> int:
    from .view import write_episode_page

    trace = Path(args.trace)
    if trace.is_dir():
        raise CommandError(f"{trace}: a folder; expected a trace file (.jsonl)")
    page = write_episode_page(trace, args.out)
    print(f"Wrote {page}")
    return 0


def _warmup(args: argparse.Namespace) -> int:
    import time

    from ._warmup import warmup

    start = time.perf_counter()
    warmup()
    print(
        f"fastsmartway: kernels compiled or loaded from cache in {time.perf_counter() - start:.1f} s"
    )
    return 0


def _config(args: argparse.Namespace) -> Any:
    from .agent import AgentConfig

    reproduction = getattr(args, "dataset", None) == "r2r-ce"  # the paper's protocol
    return AgentConfig(
        fpbr=not args.no_fpbr,
        fpbr_prediction=(args.fpbr or ("paper" if reproduction else "carried")) == "carried",
        disambiguation=not args.no_disambiguation,
        max_steps=args.max_steps,
        # a reproduction of the paper's Table II runs its motion as answered (docs/evaluation.md)
        motion_profile=args.profile or ("paper" if reproduction else "safe"),
        reply_profile=args.reply,
    )


class NavigatorFactory:
    """Builds a Navigator for an environment (picklable, for process pools).

    The built-in simulator's environment (it has a ``simulator``) drives the navigator with
    its world as sensor and robot and tags with the ground truth; any other environment
    (habitat) is its own sensor and robot, tagged by the MLLM when a real one answers.
    ``mllm`` is ``"oracle"`` (the built-in simulator only), ``"random"`` or ``"openai"``;
    ``tagger`` ``"auto"`` (that rule), ``"none"``, ``"mllm"`` or ``"ram"`` (with
    ``ram_weights``).
    """

    def __init__(
        self,
        mllm: str,
        config: Any,
        openai: dict[str, Any],
        tagger: str = "auto",
        ram: tuple[str, str] | None = None,
        order: str = "paper",
        keep_images: bool = False,
    ) -> None:
        self.mllm, self.config, self.openai = mllm, config, openai
        self.tagger, self.ram, self.order = tagger, ram, order
        self.keep_images = keep_images

    def _tagger(self, world: Any, model: Any) -> Any:
        from .sim import GroundTruthTagger

        if self.tagger == "none":
            return None
        if self.tagger == "ram":
            assert self.ram is not None
            return _ram_tagger(*self.ram)
        if self.tagger == "mllm" or (self.tagger == "auto" and world is None):
            if self.mllm != "openai":
                if self.tagger == "mllm":
                    raise CommandError("--tagger mllm needs a real MLLM (--mllm openai)")
                return None
            from .tagger import MLLMTagger

            return MLLMTagger(model)
        return GroundTruthTagger(world)

    def __call__(self, env: Any) -> Any:
        from .navigator import Navigator
        from .sim import OracleMLLM, RandomMLLM

        world = getattr(env, "simulator", None)
        episode = (world or env).episode
        model: Any
        if self.mllm == "oracle":
            if world is None:
                raise CommandError("the oracle reads the built-in simulator's map: not this one")
            model = OracleMLLM(world)
        elif self.mllm == "random":
            # CRC32, not hash(): string hashing is salted per process, so runs would differ
            model = RandomMLLM(seed=zlib.crc32(str(episode.episode_id).encode()))
        else:
            from .client import OpenAIChat

            model = OpenAIChat.from_env(**self.openai)
        tagger = self._tagger(world, model)
        body = env if world is None else world
        from .render import PromptLibrary

        navigator = Navigator(model, body, body, tagger=tagger, config=self.config,
                              library=PromptLibrary(order=self.order),
                              keep_images=self.keep_images)  # fmt: skip
        if self.mllm == "openai":  # this episode's client: closed with its navigator
            weakref.finalize(navigator, model.close)
            navigator.close = _closing(navigator.close, model.close)  # type: ignore[method-assign]
        return navigator


@functools.lru_cache(maxsize=2)
def _ram_tagger(weights: str, variant: str) -> Any:
    """RAM, loaded once per process and weights (episodes and workers reuse it)."""
    from .tagger import RAMTagger

    return RAMTagger.load(weights, variant=variant)


def _streams(choice: str, openai: dict[str, Any]) -> bool:
    """Whether the run's model streams its replies (the flag, else FASTSMARTWAY_STREAM)."""
    if choice != "openai":
        return False
    from .client import OpenAIChat

    with OpenAIChat.from_env(**openai) as chat:
        return chat.streaming


def _tagger_name(args: argparse.Namespace) -> str:
    """The tagger as the results file and the report name it."""
    if args.tagger == "ram":
        return f"ram ({args.ram_variant}, {Path(args.ram_weights).name})"
    return str(args.tagger)


def _tagging(args: argparse.Namespace) -> tuple[str, tuple[str, str] | None]:
    """The --tagger choice and RAM's (weights, variant), checked before anything runs."""
    if args.tagger != "ram":
        if args.ram_weights:
            raise CommandError("--ram-weights is for --tagger ram")
        return args.tagger, None
    if not args.ram_weights:
        raise CommandError("--tagger ram needs --ram-weights PATH (RAM or RAM++ weights, .pth)")
    _ram_tagger(args.ram_weights, args.ram_variant)  # a missing file or package: one line now
    return "ram", (args.ram_weights, args.ram_variant)


def _closing(*closes: Any) -> Any:
    """One close() that calls each of ``closes`` in turn."""

    def close() -> None:
        for each in closes:
            each()

    return close


def _openai_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    openai: dict[str, Any] = {}
    if args.model:
        openai["model"] = args.model
    if args.base_url:
        openai["base_url"] = args.base_url
    if args.response_format:
        openai["response_format"] = args.response_format
    if args.stream is not None:
        openai["stream"] = args.stream
    elif args.command == "stretch" and not os.environ.get("FASTSMARTWAY_STREAM"):
        openai["stream"] = True  # a robot waits for every reply: act on the action (docs/mllm.md)
    return openai


def _choose_mllm(args: argparse.Namespace) -> tuple[str, dict[str, Any]]:
    openai = _openai_kwargs(args)
    choice = args.mllm
    if choice == "auto":
        if os.environ.get("FASTSMARTWAY_MODEL") or args.model:
            choice = "openai"
        else:
            print(
                "fastsmartway: no MLLM configured, using the privileged oracle baseline; set FASTSMARTWAY_MODEL "
                "(and OPENAI_API_KEY / OPENAI_BASE_URL) or pass --mllm openai --model NAME to use a real model.",
                file=sys.stderr,
            )
            choice = "oracle"
    if choice == "openai":
        from .client import OpenAIChat

        chat = OpenAIChat.from_env(**openai)  # fail early, with one line, on a bad configuration
        chat.close()
        if chat.base_url == "https://api.openai.com/v1" and not os.environ.get("OPENAI_API_KEY"):
            raise CommandError(
                "no OPENAI_API_KEY is set: the run would send its requests to "
                "https://api.openai.com/v1 without a key (set it, or OPENAI_BASE_URL / "
                "--base-url for a local server)"
            )
    return choice, openai


def _print_step(record: Any) -> None:
    from .records import command_to_json

    print(f"[step {record.index}] {record.phase}")
    for sentence in record.sentences:
        print(f"  {sentence}")
    if record.decision is not None:
        d = record.decision.to_json_dict()
        option = d.get("Action Option", f"image {d.get('Selected Image')}")
        degree = f" {d['Degree']} deg" if d.get("Degree") is not None else ""
        print(
            f"  decision: {option}{degree}, safe distance {d.get('Safe Distance')} m — {d.get('Thought', '')}"
        )
    if record.failure:
        print(f"  failure: {record.failure}")
    for clamp in record.clamps:
        print(f"  clamp: {clamp.reason}: {clamp.requested_m:.2f} -> {clamp.allowed_m:.2f} m")
    for note in record.notes:
        print(f"  note: {note}")
    if record.command is not None:
        print(f"  command: {json.dumps(command_to_json(record.command))}")
    t = record.timings
    print(
        f"  timings: perception {t.perception * 1e3:.1f} ms, describe {t.describe * 1e3:.1f} ms, "
        f"prompt {t.prompt * 1e3:.1f} ms, inference {t.inference * 1e3:.1f} ms, total {t.total * 1e3:.1f} ms"
    )


def _demo(args: argparse.Namespace) -> int:
    from ._warmup import warmup
    from .eval.runner import score_episode
    from .eval.scoring import Scoring
    from .navigator import Navigator
    from .sim import ProceduralEnvironment, generate_episode, generate_scene

    config = _config(args)  # bad settings fail before anything is printed or written
    out = _out_folder(args.out)
    choice, openai = _choose_mllm(args)
    out.mkdir(parents=True, exist_ok=True)
    scene = generate_scene(args.seed)
    episode = generate_episode(scene, args.seed)
    env = ProceduralEnvironment()
    env.reset(episode)
    navigator: Navigator = NavigatorFactory(
        choice, config, openai, *_tagging(args), keep_images=args.images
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
    navigator.reset(episode.instruction, trace_path=trace)
    endpoints = [env.position()]  # after each step: where it ends in the dense path
    while not navigator.done:
        _print_step(navigator.step())
        endpoints.append(env.position())
    result = navigator.result()
    navigator.close()
    positions = env.path()  # the dense path (every 0.25 m), as the evaluation scores it
    # the evaluation's own scoring of the episode, under its default rule (VLN-CE's)
    m = score_episode(episode, env, positions, result.stop_called, Scoring.make("vlnce"))
    print(
        f"\nDone: {result.done_reason}. NE {m['navigation_error']:.2f} m, SR {m['success']:.0f}, "
        f"SPL {m['spl']:.2f}, nDTW {m['ndtw']:.2f}, TL {m['path_length']:.2f} m, "
        f"OSR {m['oracle_success']:.0f}"
    )
    _demo_pictures(out, scene, episode, (positions, endpoints), m, result)
    if "AuthenticationError" in (result.done_reason or ""):
        raise CommandError("the episode ended on an authentication error: check the API key")
    return 0


EXIT_SOME_ERRORS = 1
"""``eval``'s exit status when some episode runs ended on an infrastructure error."""
EXIT_ALL_ERRORS = 3
"""``eval``'s exit status when every episode run did (2 is a usage or configuration error)."""


def _demo_pictures(out: Path, scene: Any, episode: Any, paths: Any, m: Any, result: Any) -> None:
    """The demo's map.png (titled with the outcome), its scene.json and the episode's map file
    (the episode page's maps: the floor plan from scene.json, the paths from the map file);
    ``paths``: the dense path, and the position after reset and after each step."""
    positions, endpoints = paths
    from .episode import habitat_to_world
    from .sim import draw_map
    from .topdown import EpisodeMap, write_episode_map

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


def _prices(args: argparse.Namespace, model: str | None) -> Any:
    """The price table: the package's, with --price-file's entries and --price-in/--price-out
    (USD per million tokens, for the run's model) on top."""
    from .eval.costs import PRICES, Price

    table = dict(PRICES)
    if args.price_file:
        try:
            data = json.loads(Path(args.price_file).read_text(encoding="utf-8"))
            for name, p in data.items():
                table[name] = Price(p["input"], p.get("cached_input", p["input"]), p["output"])
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as err:
            raise CommandError(
                f"--price-file {args.price_file}: expected {{model: {{input, output[, "
                f"cached_input]}}}} in USD per million tokens ({type(err).__name__}: {err})"
            ) from err
    if (args.price_in is None) != (args.price_out is None):
        raise CommandError("--price-in and --price-out go together (USD per million tokens)")
    if args.price_in is not None:
        if not model:
            raise CommandError("--price-in/--price-out price the run's model: name it (--model)")
        table[model] = Price(args.price_in, args.price_in, args.price_out)
    return table


def _eval_checks(args: argparse.Namespace, choice: str, model: str | None, prices: Any) -> None:
    """What can be known to fail before the first request: a missing extra, an unpriced model
    under a cap, and (unless --no-preflight) the server itself."""
    from .eval.costs import price_for

    if args.dtw == "fastdtw":
        try:
            import fastdtw  # noqa: F401
        except ImportError as err:
            raise CommandError(
                "--dtw fastdtw needs the fastdtw extra: pip install 'fastsmartway[fastdtw]'"
            ) from err
    if choice != "openai":
        return
    if args.max_cost_usd is not None and price_for(model, prices) is None:
        raise CommandError(
            f"--max-cost-usd: the model {model!r} has no price, so the cap could not hold; "
            "give --price-in and --price-out (USD per million tokens) or --price-file"
        )
    if not args.no_preflight:
        from .client import OpenAIChat

        with OpenAIChat.from_env(**_openai_kwargs(args)) as chat:
            chat.preflight()


def _offline_inputs(args: argparse.Namespace, folder: str) -> tuple[Any, Any, Any, Any]:
    """Settings, rows, episodes and an environment factory of the eval in ``folder``."""
    from .eval.offline import read_results
    from .habitat import HabitatFactory
    from .sim import ProceduralEnvironment, procedural_episodes

    settings, rows = read_results(folder)
    ids = settings.get("episodes") or []
    if settings.get("dataset") == "r2r-ce":
        make_environment: Any = HabitatFactory(
            args.scenes, python=args.habitat_python, backend=args.habitat_backend
        )
        return settings, rows, _habitat_episodes(args), make_environment
    episodes = procedural_episodes(max(1, len(ids)), int(settings.get("seed") or 0))
    return settings, rows, episodes, ProceduralEnvironment


def _eval_offline(args: argparse.Namespace) -> int:
    """--rescore: the report under another rule; --replay: the rows again from the traces."""
    from .eval.offline import comparable, replay_rows, rescore
    from .eval.scoring import Scoring

    folder = args.rescore or args.replay
    settings, rows, episodes, make_environment = _offline_inputs(args, folder)
    scoring = Scoring.make(args.protocol, dtw=args.dtw)
    if args.rescore:
        report = rescore(rows, episodes, make_environment, scoring, settings)
        stem = f"report-{args.protocol}-{args.dtw}"
        json_path, md_path = report.write(folder, stem)
        print(report.markdown())
        print(f"Wrote {json_path} and {md_path} (no model was asked)")
        return 0
    pairs = replay_rows(folder, rows, episodes, make_environment, scoring)
    differing = [a.key for a, b in pairs if comparable(a) != comparable(b)]
    print(f"Replayed {len(pairs)} run(s) from their traces: {len(pairs) - len(differing)} "
          "reproduced their rows exactly (measured seconds and trace names aside)")  # fmt: skip
    if differing:
        raise CommandError(f"{len(differing)} replayed row(s) differ: {differing[:10]}")
    return 0


def _eval_estimate(args: argparse.Namespace) -> int:
    """``eval --estimate``: the planned run's tokens and dollars, no model called."""
    from .eval.costs import price_for
    from .eval.estimate import estimate_run, length_scale, table

    model = args.model or os.environ.get("FASTSMARTWAY_MODEL") or "gpt-4o"
    price = price_for(model, _prices(args, model))
    if price is None:
        raise CommandError(f"no price for {model!r}: give --price-in and --price-out (USD per 1M)")
    config = _config(args)
    scale, count = 1.0, args.episodes or 50
    if args.dataset == "r2r-ce":
        if not args.episodes_file:
            raise CommandError("--estimate --dataset r2r-ce needs --episodes-file (their lengths)")
        from .eval.r2r import load_r2r_ce

        episodes = load_r2r_ce(args.episodes_file, args.gt_file, strict_gt=False)
        count = args.episodes or len(episodes)
        scale = length_scale(episodes[:count])
    tagger = args.tagger == "mllm" or (args.tagger == "auto" and args.dataset == "r2r-ce")
    try:
        estimates = estimate_run(price, episodes=count, runs=args.runs, order=args.order,
                                 mllm_tagger=tagger, length_scale=scale, config=config)  # fmt: skip
    except ImportError as err:
        raise CommandError(f"--estimate counts tokens offline: pip install "
                           f"'fastsmartway[tokens]' ({err})") from err  # fmt: skip
    print(table(estimates, model))
    if scale != 1.0:
        print(f"(decisions per episode scaled by {scale:.2f}: the planned episodes' mean "
              "start-goal geodesic against the procedural ones'.)")  # fmt: skip
    print(f"Tagger: {'the MLLM, one more call per step' if tagger else args.tagger}.")
    return 0


def _eval(args: argparse.Namespace) -> int:
    from .eval.runner import evaluate
    from .sim import ProceduralEnvironment, procedural_episodes

    if args.dtw is None:  # a reproduction measures nDTW as VLN-CE's measures.py does
        args.dtw = "fastdtw" if args.dataset == "r2r-ce" else "exact"
    if args.rescore or args.replay:
        return _eval_offline(args)
    if args.estimate:
        return _eval_estimate(args)
    if (args.episodes is not None and args.episodes < 1) or args.runs < 1 or args.workers < 1:
        raise CommandError("--episodes, --runs and --workers must be positive")
    config = _config(args)  # a bad setting fails before anything is written
    out = _out_folder(args.out)
    if args.dataset == "r2r-ce":
        episodes, make_environment, make_navigator, choice, openai = _habitat_run(args, config)
    else:
        choice, openai = _choose_mllm(args)
        episodes = procedural_episodes(args.episodes or 20, args.seed)
        make_environment, make_navigator = (
            ProceduralEnvironment, NavigatorFactory(choice, config, openai, *_tagging(args), order=args.order,
                             keep_images=args.images and not args.no_traces),
        )  # fmt: skip
    model = (
        openai.get("model") or os.environ.get("FASTSMARTWAY_MODEL")
        if choice == "openai"
        else choice
    )
    prices = _prices(args, model if choice == "openai" else None)
    _eval_checks(args, choice, model, prices)
    settings = {"mllm": choice, "model": model, "config": config.to_dict(), "seed": args.seed,
                "dataset": args.dataset, "tagger": _tagger_name(args), "order": args.order,
                "stream": _streams(choice, openai)}  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    report = evaluate(
        episodes, make_environment, make_navigator, runs=args.runs, workers=args.workers,
        results_path=out / "results.jsonl", progress=not args.no_progress, settings=settings,
        fresh=args.fresh, protocol=args.protocol, dtw=args.dtw, max_cost_usd=args.max_cost_usd,
        prices=prices, trace_dir=None if args.no_traces else out / "traces",
        errors_as_failures=args.count_errors_as_failures,
    )  # fmt: skip
    if hasattr(make_environment, "close"):
        make_environment.close()  # a habitat bridge's process ends here
    json_path, md_path = report.write(out)
    if args.dataset != "r2r-ce":
        _write_scenes(report, episodes, out)
    from .view import write_report_pages

    html_path = write_report_pages(report, out)
    print(report.markdown())
    print(f"Wrote {json_path}, {md_path}, {html_path} and {out / 'results.jsonl'}")
    return _eval_status(report)


def _write_scenes(report: Any, episodes: Sequence[Any], out: Path) -> None:
    """Beside each procedural episode's trace, its scene (``<trace stem>.scene.json``), for the
    episode page's map."""
    from .sim import generate_scene

    by_id = {str(e.episode_id): e for e in episodes}
    for row in report.rows:
        episode = by_id.get(row.episode_id)
        if row.trace and episode is not None and episode.scene_id.startswith("procedural/"):
            seed = int(episode.scene_id.split("/", 1)[1])
            target = (out / row.trace).with_suffix(".scene.json")
            if target.parent.is_dir():
                target.write_text(generate_scene(seed).to_json(), encoding="utf-8")


def _eval_status(report: Any) -> int:
    """0, or (with one line on stderr naming the most common error) 1 when some runs errored
    and 3 when all did."""
    if report.resumed:
        print(f"fastsmartway: resumed {report.resumed} finished run(s) from the results file; "
              f"retried {report.retried} that had ended on an error", file=sys.stderr)  # fmt: skip
    summary = report.error_summary()
    if summary is None:
        return 0
    message, count = summary
    print(
        f"fastsmartway: {report.errors} of {len(report.rows)} episode runs ended on an "
        f"infrastructure error (not scored; run again to retry them); most common ({count}): "
        f"{message[:300]}",
        file=sys.stderr,
    )
    return EXIT_ALL_ERRORS if report.finished == 0 else EXIT_SOME_ERRORS


def _habitat_episodes(args: argparse.Namespace) -> Any:
    from .eval.r2r import load_r2r_ce
    from .habitat import opennav100_ids

    if not args.episodes_file or not args.scenes:
        raise CommandError("--dataset r2r-ce needs --episodes-file and --scenes")
    episodes = load_r2r_ce(args.episodes_file, args.gt_file, strict_gt=False)
    if getattr(args, "subset", "all") == "opennav100":
        wanted = set(opennav100_ids())
        episodes = [e for e in episodes if str(e.episode_id) in wanted]
        if not episodes:
            raise CommandError(f"{args.episodes_file}: none of the opennav100 episodes is in it")
    return episodes


def _habitat_run(args: argparse.Namespace, config: Any) -> Any:
    from .habitat import HabitatFactory

    episodes = _habitat_episodes(args)
    if args.episodes is not None and args.episodes < len(episodes):
        episodes = episodes[: args.episodes]
    if args.mllm == "oracle":
        raise CommandError("--mllm oracle reads the built-in simulator's map: use random or openai")
    choice, openai = ("random", {}) if args.mllm == "random" else _choose_mllm(args)
    if choice == "oracle":
        raise CommandError(
            "no MLLM configured for habitat: set FASTSMARTWAY_MODEL (and OPENAI_API_KEY) or "
            "pass --mllm random"
        )
    from .habitat import HabitatConfig

    factory = HabitatFactory(args.scenes, python=args.habitat_python, backend=args.habitat_backend,
                             config=HabitatConfig(forward_remainder=args.forward_remainder))  # fmt: skip
    return (
        episodes,
        factory,
        NavigatorFactory(
            choice,
            config,
            openai,
            *_tagging(args),
            order=args.order,
            keep_images=args.images and not args.no_traces,
        ),
        choice,
        openai,
    )


def _yaw_list(text: str) -> tuple[float, ...]:
    """``--panorama-yaws``: comma-separated finite degrees."""
    try:
        yaws = tuple(float(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated degrees such as 0,30,60, got {text!r}"
        ) from None
    if not yaws or not all(math.isfinite(y) for y in yaws):
        raise argparse.ArgumentTypeError(f"expected finite degrees, got {text!r}")
    return yaws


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
    return _choose_mllm(args)[1]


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


def _stretch(args: argparse.Namespace) -> int:
    from .client import OpenAIChat
    from .navigator import Navigator
    from .robots.realsense import RealSenseCamera
    from .robots.stretch import StretchRobot, open_stretch

    config = _config(args)
    if args.panorama_yaws is not None:
        config = dataclasses.replace(config, panorama_yaws_deg=args.panorama_yaws)
    openai = _robot_mllm(args)  # a configuration error is found before the robot is touched
    tagging, ram = _tagging(args)  # and RAM's weights and package
    out = _out_folder(args.out)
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
                tagger = _ram_tagger(*ram)
            elif tagging in ("auto", "mllm"):  # the robot asks its model for the tags
                from .tagger import MLLMTagger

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


def _habitat_check(args: argparse.Namespace) -> int:
    from .errors import FastSmartWayError
    from .eval.r2r import load_r2r_ce
    from .habitat import HabitatFactory, opennav100_ids, resolve_scene
    from .habitat.check import run_checks, table

    path = args.episodes_file
    if path is None:
        raise CommandError("--episodes-file: give VLN-CE's val_unseen.json.gz (or the shipped 100)")
    episodes = load_r2r_ce(path)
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


def _out_folder(value: str) -> Path:
    """The output folder, made if missing.

    Raises:
        CommandError: empty, a file, or a folder that cannot be made (said in one line).
    """
    if not value.strip():
        raise CommandError("--out: expected a folder name, got an empty string")
    path = Path(value)
    if path.exists() and not path.is_dir():
        raise CommandError(f"--out {value}: a file is there; expected a folder for the output")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        reason = err.strerror or type(err).__name__
        raise CommandError(f"--out {value}: cannot make the folder ({reason})") from err
    return path


MAX_DEPTH_FILE_BYTES = 256 * 1024 * 1024


MAX_DEPTH_PIXELS = 64 * 1024 * 1024
"""The most pixels a depth image given to ``describe`` may declare (checked before decoding)."""


def _check_npy_header(file: Path) -> None:
    """Refuse an .npy whose header declares more than the file holds (or an absurd size),
    before numpy allocates anything."""
    import numpy as np

    try:
        with file.open("rb") as handle:
            version = np.lib.format.read_magic(handle)
            read = {
                (1, 0): np.lib.format.read_array_header_1_0,
                (2, 0): np.lib.format.read_array_header_2_0,
            }.get(version)
            if read is None:
                return  # a newer format: numpy's own reader checks it
            shape, _, dtype = read(handle)
            offset = handle.tell()
    except (ValueError, OSError, EOFError, SyntaxError):
        return  # not an .npy header at all (an .npz, garbage): numpy's reader says which
    declared = int(np.prod(shape, dtype=np.float64)) * dtype.itemsize
    if declared > file.stat().st_size - offset or declared > MAX_DEPTH_FILE_BYTES:
        raise CommandError(
            f"{file}: not a readable .npy array: its header declares shape {shape} "
            f"({declared} bytes) but the file holds {file.stat().st_size - offset}"
        )


def _load_depth(path: str, scale: float | None) -> Any:
    import numpy as np

    file = Path(path)
    if file.is_dir():
        raise CommandError(f"{path}: a folder; expected a depth image file (.npy or .png)")
    if not file.is_file():
        raise CommandError(f"{path}: no such file")
    if file.stat().st_size > MAX_DEPTH_FILE_BYTES:
        raise CommandError(f"{path}: over {MAX_DEPTH_FILE_BYTES} bytes; not a depth image")
    suffix = file.suffix.lower()
    if suffix == ".npy":
        _check_npy_header(file)
        try:
            array = np.load(file, allow_pickle=False)
        except (ValueError, OSError, EOFError) as err:
            raise CommandError(f"{path}: not a readable .npy array ({err})") from err
        if not isinstance(array, np.ndarray):  # an .npz archive saved under a .npy name
            raise CommandError(f"{path}: an .npz archive, expected one .npy array")
        return array, scale
    if suffix == ".png":
        from PIL import Image, UnidentifiedImageError

        try:
            with Image.open(file) as image:  # reads the header only
                if image.width * image.height > MAX_DEPTH_PIXELS:
                    raise CommandError(
                        f"{path}: declares {image.width} x {image.height} pixels, over "
                        f"{MAX_DEPTH_PIXELS}; not a depth image"
                    )
                mode = image.mode
                array = np.array(image)
        except (UnidentifiedImageError, OSError, ValueError, Image.DecompressionBombError) as err:
            raise CommandError(f"{path}: not a readable PNG ({err})") from err
        if array.dtype != np.uint16 and mode not in ("I;16", "I"):
            raise CommandError(f"{path}: expected a 16-bit depth PNG, got mode {mode}")
        if scale is None:
            raise CommandError(f"{path}: a 16-bit PNG needs --depth-scale (0.001 for millimetres)")
        return array.astype(np.uint16), scale
    raise CommandError(f"{path}: expected a .npy or .png depth image")


def _describe_bag(args: argparse.Namespace) -> int:
    from .describe import describe_frontal
    from .robots.ros import read_depth_bag

    if not args.depth_topic or not args.info_topic:
        raise CommandError("--bag needs --depth-topic and --info-topic")
    rows = []
    start = None
    for stamp, view in read_depth_bag(args.bag, args.depth_topic, args.info_topic,
                                      height_m=args.height, pitch_deg=args.pitch):  # fmt: skip
        start = stamp if start is None else start
        description = describe_frontal([view])
        seconds = (stamp - start) / 1e9
        print(f"t = {seconds:.2f} s")
        for sentence in description.sentences:
            print(f"  {sentence}")
        rows.append((seconds, [d.distance_m for d in description.directions],
                     [d.label for d in description.directions]))  # fmt: skip
    if not rows:
        raise CommandError(f"{args.bag}: no depth image after a CameraInfo on {args.info_topic}")
    if args.plot:
        _plot_distances(rows, args.plot)
        print(f"Wrote {args.plot}")
    return 0


def _plot_distances(rows: list[Any], path: str) -> None:
    """The five frontal distances over time as a line chart (Pillow): axes with ticks and
    units, a title and a legend of the five directions."""
    from PIL import Image, ImageDraw

    from .sim.maps import font, nice_step

    width, height = 760, 380
    left, right, top, bottom = 60, 190, 40, 44
    image = Image.new("RGB", (width, height), "white")
    draw = ImageDraw.Draw(image)
    face, big = font(11), font(13)
    t_end = max(rows[-1][0], 1e-9)
    d_top = max((d for _, ds, _ in rows for d in ds if d is not None), default=1.0) or 1.0
    colours = ["#1f77b4", "#2ca02c", "#000000", "#ff7f0e", "#d62728"]
    x1, y1 = width - right, height - bottom

    def xy(t: float, d: float) -> tuple[float, float]:
        return left + (x1 - left) * t / t_end, y1 - (y1 - top) * d / d_top

    draw.text((left, 8), f"Frontal distances over {t_end:.1f} s of the recording", font=big,
              fill="black")  # fmt: skip
    for value, horizontal in ((t_end, True), (d_top, False)):
        step = nice_step(value)
        for k in range(int(value / step + 1e-9) + 1):
            tick = k * step
            if horizontal:
                x, _ = xy(tick, 0.0)
                draw.line([(x, y1), (x, y1 + 4)], fill="gray")
                draw.text((x - 8, y1 + 6), f"{tick:g}", font=face, fill="black")
            else:
                _, y = xy(0.0, tick)
                draw.line([(left - 4, y), (x1, y)], fill="#e6e6e6")
                draw.text((left - 34, y - 6), f"{tick:g}", font=face, fill="black")
    draw.line([(left, y1), (x1, y1)], fill="gray")
    draw.line([(left, top), (left, y1)], fill="gray")
    draw.text(((left + x1) / 2 - 20, y1 + 22), "time (s)", font=face, fill="black")
    draw.text((left + 6, top - 4), "distance (m)", font=face, fill="black")
    for k, colour in enumerate(colours):
        points = [xy(t, ds[k]) for t, ds, _ in rows if ds[k] is not None]
        if len(points) > 1:
            draw.line(points, fill=colour, width=2)
        draw.line([(x1 + 14, top + 8 + 18 * k), (x1 + 32, top + 8 + 18 * k)], fill=colour, width=3)
        draw.text((x1 + 38, top + 2 + 18 * k), rows[0][2][k], font=face, fill=colour)
    image.save(path)


def _describe(args: argparse.Namespace) -> int:
    from .camera import Intrinsics, View
    from .describe import describe_frontal, describe_panorama
    from .errors import FastSmartWayError

    if args.bag:
        return _describe_bag(args)
    if not args.depth:
        raise CommandError(
            "give depth images (.npy / .png) or --bag with --depth-topic and --info-topic"
        )
    n = len(args.depth)
    if args.yaw:
        yaws = args.yaw
    elif n == 3:
        yaws = [30.0, 0.0, -30.0]
    elif n == 12 or args.panorama:
        yaws = [30.0 * i for i in range(n)]
    elif n == 1:
        yaws = [0.0]
    else:
        raise CommandError(
            f"give one --yaw per image for {n} images (3 default to 30 0 -30, 12 to 0..330)"
        )
    if len(yaws) != n:
        raise CommandError(f"{n} images but {len(yaws)} --yaw values")
    views = []
    for path, yaw in zip(args.depth, yaws, strict=True):
        depth, scale = _load_depth(path, args.depth_scale)
        if depth.ndim != 2 or depth.size == 0:
            raise CommandError(
                f"{path}: expected a non-empty 2-D depth image, got shape {depth.shape}"
            )
        try:
            k = Intrinsics.from_hfov(depth.shape[1], depth.shape[0], args.hfov)
            views.append(View(depth=depth, intrinsics=k, yaw_deg=yaw, height_m=args.height,
                              pitch_deg=args.pitch, depth_scale=scale))  # fmt: skip
        except FastSmartWayError as err:
            raise CommandError(f"{path}: {err}") from err
    description = describe_panorama(views) if args.panorama else describe_frontal(views)
    print(description.text)
    return 0


def _prompt_start(args: argparse.Namespace, config: Any) -> tuple[Any, Any, Any]:
    """The procedural start state of the asked phase: episode, observation and agent state."""
    import dataclasses

    from .agent import State
    from .decisions import Subgoal, UpdatedHistory
    from .describe import describe_frontal, describe_panorama
    from .phases import PHASES, Phase, phase_named
    from .render import Observation
    from .sim import GroundTruthTagger, Simulator, generate_episode, generate_scene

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


def _prompt(args: argparse.Namespace) -> int:
    from .agent import prompt_context
    from .render import PromptLibrary

    config = _config(args)
    library = PromptLibrary(template_dir=args.templates, order=args.order)
    episode, observation, state = _prompt_start(args, config)
    # the navigator's own context builder: the reply and motion profiles shape the prompt
    prompt = library.render(prompt_context(episode.instruction, observation, state, config))
    if args.tokens:
        from .tokens import count_prompt_tokens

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


class _PipeSafe:
    """stdout that a reader closing early (``fastsmartway demo | head -3``) cannot break: the
    rest of the output goes nowhere and the command goes on (its files are still written)."""

    def __init__(self, stream: Any) -> None:
        self._stream = stream
        self._closed = False

    def write(self, text: str) -> int:
        if not self._closed:
            try:
                return int(self._stream.write(text))
            except BrokenPipeError:
                self._silence()
        return len(text)

    def flush(self) -> None:
        if not self._closed:
            try:
                self._stream.flush()
            except BrokenPipeError:
                self._silence()

    def _silence(self) -> None:
        """The reader is gone: later writes and flushes (at exit too) go to /dev/null."""
        self._closed = True
        with contextlib.suppress(OSError, ValueError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), self._stream.fileno())

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    if not isinstance(sys.stdout, _PipeSafe):
        sys.stdout = _PipeSafe(sys.stdout)
    args = _parser().parse_args(argv)
    from .errors import FastSmartWayError

    handlers = {
        "demo": _demo,
        "eval": _eval,
        "describe": _describe,
        "prompt": _prompt,
        "warmup": _warmup,
        "habitat-check": _habitat_check,
        "view": _view,
        "stretch": _stretch,
    }
    try:
        return handlers[args.command](args)
    except (CommandError, FastSmartWayError, OSError, ValueError) as err:
        message = str(err).splitlines()[0] if str(err) else type(err).__name__
        print(f"fastsmartway: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("fastsmartway: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
