"""``fastsmartway eval``: an evaluation (procedural or R2R-CE), offline rescoring and replay, the estimate."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..factory import NavigatorFactory
from .common import (
    EXIT_ALL_ERRORS,
    EXIT_SOME_ERRORS,
    CommandError,
    agent_config,
    agent_flags,
    choose_mllm,
    habitat_flags,
    image_flags,
    mllm_flags,
    openai_kwargs,
    out_folder,
    sampling,
    streams,
    tagger_flags,
    tagger_name,
    tagging_choice,
)

__all__ = ["eval_parser", "run_arm", "run_eval", "status_of"]

PROCEDURAL_EPISODES = 20
"""Procedural episodes `eval` runs, and `eval --estimate` prices, without `--episodes`."""


def eval_parser(commands: Any) -> None:
    ev = commands.add_parser("eval", help="evaluate on N procedural episodes")
    ev.add_argument(
        "--episodes",
        type=int,
        help=f"number of episodes (default {PROCEDURAL_EPISODES} procedural; all of R2R-CE)",
    )
    _pinning_flags(ev)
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
    habitat_flags(ev)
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
    _rate_flags(ev)
    ev.add_argument(
        "--fresh",
        action="store_true",
        help="start the results file over (by default a run resumes one with equal settings)",
    )
    _eval_trust_flags(ev)
    mllm_flags(ev)
    tagger_flags(ev)
    image_flags(ev, True)
    ev.add_argument(
        "--order", choices=("paper", "cache_friendly"), default="paper",
        help="prompt order: the paper's, or the static instructions first (a longer prefix "
        "the server can cache; docs/latency.md)",
    )  # fmt: skip
    agent_flags(ev)


def _pinning_flags(ev: argparse.ArgumentParser) -> None:
    ev.add_argument(
        "--seed", type=int, default=None,
        help="first scene seed (default 0); given, also the model's sampling seed (servers that "
        "take one, as the OpenAI API does), recorded in the results' settings",
    )  # fmt: skip
    ev.add_argument(
        "--ablate", metavar="SWITCH,...", type=_switches,
        help="run the full configuration and arms with these switches off (fpbr, "
        "disambiguation: each alone and all together), each in OUT/<arm>/, then OUT/compare.*",
    )  # fmt: skip


def _switches(text: str) -> tuple[str, ...]:
    from .ablate import SWITCHES

    names = tuple(n.strip() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in SWITCHES]
    if not names or unknown or len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(
            f"expected distinct switches from {', '.join(SWITCHES)}, got {text!r}"
        )
    return names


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


def _rate_flags(ev: argparse.ArgumentParser) -> None:
    ev.add_argument("--tpm", type=int, help="tokens per minute every worker together stays "
                    "under (the server's rate-limit headers are followed either way)")  # fmt: skip
    ev.add_argument("--rpm", type=int, help="requests per minute every worker together stays under")


def _prices(args: argparse.Namespace, model: str | None) -> Any:
    """The price table: the package's, with --price-file's entries and --price-in/--price-out
    (USD per million tokens, for the run's model) on top."""
    from ..eval.costs import PRICES, Price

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
    from ..eval.costs import price_for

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
        from ..client import OpenAIChat

        with OpenAIChat.from_env(**openai_kwargs(args)) as chat:
            chat.preflight()


def _offline_inputs(args: argparse.Namespace, folder: str) -> tuple[Any, Any, Any, Any]:
    """Settings, rows, episodes and an environment factory of the eval in ``folder``."""
    from ..eval.offline import read_results
    from ..habitat import HabitatFactory
    from ..sim import ProceduralEnvironment, procedural_episodes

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
    from ..eval.offline import comparable, replay_rows, rescore
    from ..eval.scoring import Scoring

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
    from ..errors import InvalidInputError
    from ..eval.costs import table_of

    try:
        prices = table_of(settings.get("prices"))
    except InvalidInputError as err:
        raise CommandError(f"{folder}/results.jsonl: settings: {err}") from err
    pairs = replay_rows(folder, rows, episodes, make_environment, scoring, prices)
    differing = [a.key for a, b in pairs if comparable(a) != comparable(b)]
    print(f"Replayed {len(pairs)} run(s) from their traces: {len(pairs) - len(differing)} "
          "reproduced their rows exactly (measured seconds and trace names aside)")  # fmt: skip
    if differing:
        raise CommandError(f"{len(differing)} replayed row(s) differ: {differing[:10]}")
    return 0


def _eval_estimate(args: argparse.Namespace) -> int:
    """``eval --estimate``: the planned run's tokens and dollars, no model called."""
    from ..eval.costs import price_for
    from ..eval.estimate import estimate_run, length_scale, table

    model = args.model or os.environ.get("FASTSMARTWAY_MODEL") or "gpt-4o"
    price = price_for(model, _prices(args, model))
    if price is None:
        raise CommandError(f"no price for {model!r}: give --price-in and --price-out (USD per 1M)")
    config = agent_config(args)
    scale, count = 1.0, args.episodes or PROCEDURAL_EPISODES  # what `eval` would run
    if args.dataset == "r2r-ce":
        if not args.episodes_file:
            raise CommandError("--estimate --dataset r2r-ce needs --episodes-file (their lengths)")
        from ..eval.r2r import load_r2r_ce

        episodes = load_r2r_ce(args.episodes_file, args.gt_file, strict_gt=False)
        count = args.episodes or len(episodes)
        scale = length_scale(episodes[:count])
    tagger = args.tagger == "mllm" or (args.tagger == "auto" and args.dataset == "r2r-ce")
    from .ablate import ablation_arms

    arms = ablation_arms(args.ablate) if args.ablate else [("", {})]
    totals: dict[str, float] = {}
    for name, off in arms:  # an ablation costs every arm: each is estimated with its switches
        try:
            estimates = estimate_run(price, episodes=count, runs=args.runs, order=args.order,
                                     mllm_tagger=tagger, length_scale=scale,
                                     config=dataclasses.replace(config, **off))  # fmt: skip
        except ImportError as err:
            raise CommandError(f"--estimate counts tokens offline: pip install "
                               f"'fastsmartway[tokens]' ({err})") from err  # fmt: skip
        print(f"Arm {name}:" if name else "", table(estimates, model), sep="\n" if name else "")
        for e in estimates:
            totals[e.profile] = totals.get(e.profile, 0.0) + e.usd_per_run[1]
    if len(arms) > 1:
        print("All arms, with caching: " + ", ".join(f"{p} ${v:.2f}" for p, v in totals.items()))
    if scale != 1.0:
        print(f"(decisions per episode scaled by {scale:.2f}: the planned episodes' mean "
              "start-goal geodesic against the procedural ones'.)")  # fmt: skip
    print(f"Tagger: {'the MLLM, one more call per step' if tagger else args.tagger}.")
    return 0


def run_eval(args: argparse.Namespace) -> int:
    if args.dtw is None:  # a reproduction measures nDTW as VLN-CE's measures.py does
        args.dtw = "fastdtw" if args.dataset == "r2r-ce" else "exact"
    if args.rescore or args.replay:
        return _eval_offline(args)
    if args.estimate:
        return _eval_estimate(args)
    if (args.episodes is not None and args.episodes < 1) or args.runs < 1 or args.workers < 1:
        raise CommandError("--episodes, --runs and --workers must be positive")
    config = agent_config(args)  # a bad setting fails before anything is written
    out = out_folder(args.out)
    if args.ablate:
        from .ablate import run_ablation

        return run_ablation(args, config, out, run_arm)
    report = run_arm(args, config, out, args.max_cost_usd)
    print(report.markdown())
    print(f"Wrote {out / 'report.json'}, {out / 'report.md'}, {out / 'report.html'} and "
          f"{out / 'results.jsonl'}")  # fmt: skip
    return status_of(report)


def _wiring(args: argparse.Namespace, config: Any) -> tuple[Any, Any, Any, str, dict[str, Any]]:
    """The episodes, environment and navigator factories, and the model choice of the run; an
    explicit ``--seed`` is also the model's sampling seed (servers that take one)."""
    from ..sim import ProceduralEnvironment, procedural_episodes

    if args.dataset == "r2r-ce":
        wired: tuple[Any, Any, Any, str, dict[str, Any]] = _habitat_run(args, config)
        return wired
    choice, openai = choose_mllm(args)
    if args.seed is not None and choice == "openai":
        openai["seed"] = args.seed
    episodes = procedural_episodes(args.episodes or PROCEDURAL_EPISODES, args.seed or 0)
    navigators = NavigatorFactory(choice, config, openai, *tagging_choice(args), order=args.order,
                                  keep_images=args.images and not args.no_traces)  # fmt: skip
    return episodes, ProceduralEnvironment, navigators, choice, openai


def run_arm(args: argparse.Namespace, config: Any, out: Path, max_cost_usd: float | None) -> Any:
    """One evaluation into ``out`` under ``config`` (an ablation runs one per arm): its report,
    written as report.json, report.md and report.html beside results.jsonl."""
    from ..eval.runner import evaluate

    episodes, make_environment, make_navigator, choice, openai = _wiring(args, config)
    model = (
        openai.get("model") or os.environ.get("FASTSMARTWAY_MODEL")
        if choice == "openai"
        else choice
    )
    prices = _prices(args, model if choice == "openai" else None)
    _eval_checks(args, choice, model, prices)
    settings = {"mllm": choice, "model": model, "config": config.to_dict(),
                "seed": args.seed or 0, "dataset": args.dataset, "tagger": tagger_name(args),
                "order": args.order, "stream": streams(choice, openai),
                "sampling": sampling(choice, openai)}  # fmt: skip
    from ..eval.costs import own_prices

    if own_prices(prices):  # the run's own prices, so that a replay prices its rows the same
        settings["prices"] = own_prices(prices)
    if args.dataset != "r2r-ce":  # a resume under another generator would mix instructions
        from ..sim.instructions import EPISODE_GENERATOR

        settings["episode_generator"] = EPISODE_GENERATOR
    out.mkdir(parents=True, exist_ok=True)
    report = evaluate(
        episodes, make_environment, make_navigator, runs=args.runs, workers=args.workers,
        results_path=out / "results.jsonl", progress=not args.no_progress, settings=settings,
        fresh=args.fresh, protocol=args.protocol, dtw=args.dtw, max_cost_usd=max_cost_usd,
        prices=prices, trace_dir=None if args.no_traces else out / "traces",
        errors_as_failures=args.count_errors_as_failures, tpm=args.tpm, rpm=args.rpm,
    )  # fmt: skip
    if hasattr(make_environment, "close"):
        make_environment.close()  # a habitat bridge's process ends here
    report.write(out)
    if args.dataset != "r2r-ce":
        _write_scenes(report, episodes, out)
    from ..report_page import write_report_pages

    write_report_pages(report, out)
    return report


def _write_scenes(report: Any, episodes: Sequence[Any], out: Path) -> None:
    """Beside each procedural episode's trace, its scene (``<trace stem>.scene.json``), for the
    episode page's map."""
    from ..sim import generate_scene

    by_id = {str(e.episode_id): e for e in episodes}
    for row in report.rows:
        episode = by_id.get(row.episode_id)
        if row.trace and episode is not None and episode.scene_id.startswith("procedural/"):
            seed = int(episode.scene_id.split("/", 1)[1])
            target = (out / row.trace).with_suffix(".scene.json")
            if target.parent.is_dir():
                target.write_text(generate_scene(seed).to_json(), encoding="utf-8")


def status_of(report: Any) -> int:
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
    from ..eval.r2r import load_r2r_ce
    from ..habitat import opennav100_ids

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
    from ..habitat import HabitatFactory

    episodes = _habitat_episodes(args)
    if args.episodes is not None and args.episodes < len(episodes):
        episodes = episodes[: args.episodes]
    if args.mllm == "oracle":
        raise CommandError(
            "--mllm oracle reads the built-in simulator's map: use follower, random or openai"
        )
    choice, openai = choose_mllm(args)
    if args.seed is not None and choice == "openai":
        openai["seed"] = args.seed
    if choice == "oracle":
        raise CommandError(
            "no MLLM configured for habitat: set FASTSMARTWAY_MODEL (and OPENAI_API_KEY) or "
            "pass --mllm random"
        )
    from ..habitat import HabitatConfig

    factory = HabitatFactory(args.scenes, python=args.habitat_python, backend=args.habitat_backend,
                             config=HabitatConfig(forward_remainder=args.forward_remainder))  # fmt: skip
    return (
        episodes,
        factory,
        NavigatorFactory(
            choice,
            config,
            openai,
            *tagging_choice(args),
            order=args.order,
            keep_images=args.images and not args.no_traces,
        ),
        choice,
        openai,
    )
