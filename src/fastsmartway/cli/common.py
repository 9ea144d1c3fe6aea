"""What the commands share: the parser class, the flag groups, the agent's settings from the
flags, the model and tagger choices, the one-line error, a step's printout.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any, NoReturn

from ..factory import ram_tagger

__all__ = [
    "EXIT_ALL_ERRORS",
    "EXIT_SOME_ERRORS",
    "CommandError",
    "Parser",
    "agent_config",
    "agent_flags",
    "choose_mllm",
    "habitat_flags",
    "image_flags",
    "mllm_flags",
    "openai_kwargs",
    "out_folder",
    "print_step",
    "sampling",
    "streams",
    "tagger_flags",
    "tagger_name",
    "tagging_choice",
    "yaw_list",
]


class Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class CommandError(Exception):
    """A user-facing command-line error (printed as one line)."""


def agent_flags(parser: argparse.ArgumentParser) -> None:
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


def habitat_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--habitat-python", help="run habitat under this interpreter (e.g. VLN-CE's python3.8)"
    )
    parser.add_argument(
        "--habitat-backend", metavar="MODULE:CLASS",
        help="a backend a bridge (under --habitat-python, else this Python) serves instead of "
        "habitat-sim, e.g. the shipped stand-in fastsmartway.habitat.standin:SimulatorBackend",
    )  # fmt: skip
    parser.add_argument(
        "--forward-remainder", choices=("floor", "execute"), default="floor",
        help="a Safe Distance not a multiple of 0.25 m: floor it (Open-Nav's high-to-low "
        "action, default) or execute the rest as one shorter step",
    )  # fmt: skip


def image_flags(parser: argparse.ArgumentParser, default: bool) -> None:
    parser.add_argument(
        "--images", action=argparse.BooleanOptionalAction, default=default,
        help="keep each prompt image (JPEG) beside the trace, for fastsmartway view "
        f"(default {'on' if default else 'off'})",
    )  # fmt: skip


def tagger_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--tagger", choices=("auto", "none", "mllm", "ram"), default="auto",
        help="object tags: auto (the built-in simulator's ground truth; the MLLM elsewhere when "
        "a real one answers), none, mllm (one more call per step), or ram (Recognize "
        "Anything, the paper's; needs --ram-weights)",
    )  # fmt: skip
    parser.add_argument("--ram-weights", help="with --tagger ram: RAM or RAM++ weights (.pth)")
    parser.add_argument("--ram-variant", choices=("ram_plus", "ram"), default="ram_plus",
                        help="with --tagger ram: the model the weights are for")  # fmt: skip


def mllm_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--mllm",
        choices=("auto", "oracle", "follower", "random", "openai"),
        default="auto",
        help="auto: a real model if FASTSMARTWAY_MODEL is set, else the oracle (default); "
        "follower: a rule-based baseline that reads only the prompts",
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


def agent_config(args: argparse.Namespace) -> Any:
    from ..agent import AgentConfig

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


def streams(choice: str, openai: dict[str, Any]) -> bool:
    """Whether the run's model streams its replies (the flag, else FASTSMARTWAY_STREAM)."""
    if choice != "openai":
        return False
    from ..client import OpenAIChat

    with OpenAIChat.from_env(**openai) as chat:
        return chat.streaming


def sampling(choice: str, openai: dict[str, Any]) -> dict[str, Any]:
    """The model's sampling parameters as the requests carry them (temperature, top_p, seed;
    None where the request does not set one), for the results' settings; empty for the
    baselines, which do not sample."""
    if choice != "openai":
        return {}
    from ..client import OpenAIChat

    with OpenAIChat.from_env(**openai) as chat:
        return {"temperature": chat.temperature, "top_p": None, "seed": chat.seed}


def tagger_name(args: argparse.Namespace) -> str:
    """The tagger as the results file and the report name it."""
    if args.tagger == "ram":
        return f"ram ({args.ram_variant}, {Path(args.ram_weights).name})"
    return str(args.tagger)


def tagging_choice(args: argparse.Namespace) -> tuple[str, tuple[str, str] | None]:
    """The --tagger choice and RAM's (weights, variant), checked before anything runs."""
    if args.tagger != "ram":
        if args.ram_weights:
            raise CommandError("--ram-weights is for --tagger ram")
        return args.tagger, None
    if not args.ram_weights:
        raise CommandError("--tagger ram needs --ram-weights PATH (RAM or RAM++ weights, .pth)")
    ram_tagger(args.ram_weights, args.ram_variant)  # a missing file or package: one line now
    return "ram", (args.ram_weights, args.ram_variant)


def openai_kwargs(args: argparse.Namespace) -> dict[str, Any]:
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


def choose_mllm(args: argparse.Namespace) -> tuple[str, dict[str, Any]]:
    openai = openai_kwargs(args)
    choice = args.mllm
    if choice == "auto":
        choice = "openai" if os.environ.get("FASTSMARTWAY_MODEL") or args.model else "oracle"
    if args.stream and choice != "openai":
        raise CommandError(
            f"--stream streams an OpenAI-compatible server's replies (--mllm openai); the "
            f"{choice} baseline answers each prompt whole, so there is nothing to stream"
        )
    if args.mllm == "auto" and choice == "oracle":
        print(
            "fastsmartway: no MLLM configured, using the privileged oracle baseline; set FASTSMARTWAY_MODEL "
            "(and OPENAI_API_KEY / OPENAI_BASE_URL) or pass --mllm openai --model NAME to use a real model.",
            file=sys.stderr,
        )
    if choice == "openai":
        from ..client import OpenAIChat

        chat = OpenAIChat.from_env(**openai)  # fail early, with one line, on a bad configuration
        chat.close()
        if chat.base_url == "https://api.openai.com/v1" and not os.environ.get("OPENAI_API_KEY"):
            raise CommandError(
                "no OPENAI_API_KEY is set: the run would send its requests to "
                "https://api.openai.com/v1 without a key (set it, or OPENAI_BASE_URL / "
                "--base-url for a local server)"
            )
    return choice, openai


def print_step(record: Any) -> None:
    from ..records import command_to_json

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


EXIT_SOME_ERRORS = 1
"""``eval``'s exit status when some episode runs ended on an infrastructure error."""


EXIT_ALL_ERRORS = 3
"""``eval``'s exit status when every episode run did (2 is a usage or configuration error)."""


def yaw_list(text: str) -> tuple[float, ...]:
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


def out_folder(value: str) -> Path:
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
