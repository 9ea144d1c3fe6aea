"""What a run will cost before it runs: every prompt of a planned run rendered and counted
offline, no model called (docs/latency.md, "What a run costs").

The oracle drives the built-in simulator through procedural episodes, so the prompts are the
ones a run renders (its panoramas, its frontal steps, its history as it grows); their tokens
are counted with the offline o200k tokenizer (``fastsmartway.tokens``, the ``tokens`` extra).
Replies are not generated: their length is the o200k count of the example reply of each
profile (``REPLY_TOKENS``). Prompt caching is modelled as OpenAI's: a prompt prefix shared with
the episode's earlier step prompts, of at least 1,024 tokens, is cached in 128-token
increments and billed at the cached price.
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from ..agent import AgentConfig
from ..chat import Prompt
from ..errors import InvalidInputError
from ..navigator import Navigator
from ..phases import Phase
from ..render import PromptLibrary, TaggingContext
from .costs import Price

__all__ = ["REPLY_TOKENS", "CostEstimate", "cacheable_tokens", "estimate_run", "length_scale"]

REPLY_TOKENS = {"paper": 291, "lean": 137}
"""o200k tokens of a decision reply per reply profile: the example replies written to each
profile's instructions in ``benchmarks/bench_latency.py`` (docs/latency.md). A panorama's reply
is counted as the paper's."""

TAG_REPLY_TOKENS_PER_IMAGE = 14
"""An MLLM tagger's reply per image: about six short names as a JSON list."""


def length_scale(planned: Sequence[Any], sample_episodes: int = 20) -> float:
    """How much longer the planned episodes are than the procedural ones the estimate walks:
    their mean start-goal geodesic over the first ``sample_episodes`` procedural episodes'
    (the oracle's decisions per episode grow with it); 1.0 when either has none."""
    from ..sim import procedural_episodes

    ours = [e.geodesic_distance for e in planned if e.geodesic_distance]
    theirs = [e.geodesic_distance for e in procedural_episodes(sample_episodes)
              if e.geodesic_distance]  # fmt: skip
    if not ours or not theirs:
        return 1.0
    return float((sum(ours) / len(ours)) / (sum(theirs) / len(theirs)))


def cacheable_tokens(shared_prefix: int) -> int:
    """The tokens of a shared prefix a server caches: none below 1,024, then 1,024 plus whole
    128-token blocks (OpenAI's published rule)."""
    if shared_prefix < 1024:
        return 0
    return 1024 + 128 * ((shared_prefix - 1024) // 128)


@dataclass(frozen=True, slots=True)
class CostEstimate:
    """One reply profile's estimate.

    Attributes:
        profile: the reply profile.
        steps_per_episode: decisions per episode (the oracle's, scaled to the planned
            episodes' length when given).
        step_input_median, step_input_p95: input tokens of a frontal step prompt.
        cached_per_step: the mean cacheable tokens of a step prompt.
        reply_per_step: reply tokens per decision.
        tagging_per_step: tagger tokens per step (input and reply; 0 without an MLLM tagger).
        usd_per_step, usd_per_step_cached: dollars per decision without and with caching.
        episodes, runs: what the run plans.
    """

    profile: str
    steps_per_episode: float
    step_input_median: float
    step_input_p95: float
    cached_per_step: float
    reply_per_step: int
    tagging_per_step: float
    usd_per_step: float
    usd_per_step_cached: float
    episodes: int
    runs: int

    @property
    def usd_per_episode(self) -> tuple[float, float]:
        """(without, with) caching."""
        return (self.usd_per_step * self.steps_per_episode,
                self.usd_per_step_cached * self.steps_per_episode)  # fmt: skip

    @property
    def usd_per_run(self) -> tuple[float, float]:
        """The whole run, every episode of every run: (without, with) caching."""
        n = self.episodes * self.runs
        return (self.usd_per_episode[0] * n, self.usd_per_episode[1] * n)


class _Recording:
    """An MLLM that records the prompts it is sent and lets ``inner`` answer."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.prompts: list[Prompt] = []

    def complete(self, prompt: Prompt, *, response_schema: Any = None) -> Any:
        self.prompts.append(prompt)
        return self.inner.complete(prompt, response_schema=response_schema)


def _walk(profile: str, seeds: int, order: str, config: AgentConfig) -> list[list[Prompt]]:
    """The decision prompts of the oracle's episodes, per episode (steps only, in order)."""
    import dataclasses

    from ..sim import GroundTruthTagger, OracleMLLM, ProceduralEnvironment, procedural_episodes

    library = PromptLibrary(order=order)
    walked: list[list[Prompt]] = []
    for episode in procedural_episodes(seeds):
        env = ProceduralEnvironment()
        env.reset(episode)
        assert env.simulator is not None
        mllm = _Recording(OracleMLLM(env.simulator))
        navigator = Navigator(mllm, env.sensor, env.robot, tagger=GroundTruthTagger(env.simulator),
                              config=dataclasses.replace(config, reply_profile=profile),
                              library=library)  # fmt: skip
        navigator.run(episode.instruction)
        walked.append([p for p in mllm.prompts if p.phase == Phase.STEP.value])
    return walked


def estimate_run(
    price: Price,
    *,
    episodes: int,
    runs: int = 1,
    order: str = "cache_friendly",
    mllm_tagger: bool = False,
    length_scale: float = 1.0,
    sample_episodes: int = 20,
    config: AgentConfig | None = None,
    profiles: Sequence[str] = ("paper", "lean"),
) -> list[CostEstimate]:
    """Tokens and dollars of a planned run, for each reply profile.

    Args:
        price: the model's prices.
        episodes, runs: the planned run.
        order: the prompt order (``"paper"`` or ``"cache_friendly"``).
        mllm_tagger: one more model call per step for the tags.
        length_scale: the planned episodes' length relative to the procedural ones (the
            decisions per episode are scaled by it).
        sample_episodes: procedural episodes the oracle walks to measure prompts.
        config: the agent's settings (FPBR, Disambiguation, ...); the defaults otherwise.

    Raises:
        InvalidInputError: a count below 1, or the ``tokens`` extra is missing.
    """
    for name, value in (
        ("episodes", episodes),
        ("runs", runs),
        ("sample_episodes", sample_episodes),
    ):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise InvalidInputError(f"{name}: expected a positive integer, got {value!r}")
    config = AgentConfig() if config is None else config
    out = []
    for profile in profiles:
        walked = _walk(profile, sample_episodes, order, config)
        inputs, cached = _step_tokens(walked)
        if not inputs:
            raise InvalidInputError("the oracle's episodes made no frontal step: nothing to count")
        steps = statistics.fmean(len(p) + 1 for p in walked) * length_scale  # + the panorama
        tagging, tag_usd = _tagging_cost(walked, price) if mllm_tagger else (0.0, 0.0)
        reply = REPLY_TOKENS[profile]
        mean_in, mean_cached = statistics.fmean(inputs), statistics.fmean(cached)
        plain = (mean_in * price.input_per_m + reply * price.output_per_m) / 1e6 + tag_usd
        with_cache = ((mean_in - mean_cached) * price.input_per_m
                      + mean_cached * price.cached_input_per_m
                      + reply * price.output_per_m) / 1e6 + tag_usd  # fmt: skip
        ordered = sorted(inputs)
        out.append(CostEstimate(
            profile, steps, statistics.median(inputs),
            float(ordered[min(len(ordered) - 1, int(0.95 * len(ordered)))]), mean_cached, reply,
            tagging, plain, with_cache, episodes, runs,
        ))  # fmt: skip
    return out


def _step_tokens(walked: list[list[Prompt]]) -> tuple[list[int], list[int]]:
    """Each step prompt's tokens, and what of it a server caches (its prefix shared with the
    episode's earlier step prompts)."""
    from ..tokens import count_prompt_tokens, shared_prefix_tokens

    inputs: list[int] = []
    cached: list[int] = []
    for prompts in walked:
        for k, prompt in enumerate(prompts):
            inputs.append(count_prompt_tokens(prompt).total)
            shared = shared_prefix_tokens(prompts[: k + 1]) if k else 0
            cached.append(cacheable_tokens(shared))
    return inputs, cached


def _tagging_cost(walked: list[list[Prompt]], price: Price) -> tuple[float, float]:
    """Tokens and dollars of one MLLM tagging call on a frontal step's three images."""
    from ..tokens import count_prompt_tokens

    first = next(prompts[0] for prompts in walked if prompts)
    images = tuple(part.image for message in first for part in message.images)
    prompt_tokens = count_prompt_tokens(PromptLibrary().render_tagging(TaggingContext(images[:3])))
    reply = 3 * TAG_REPLY_TOKENS_PER_IMAGE
    usd = (prompt_tokens.total * price.input_per_m + reply * price.output_per_m) / 1e6
    return float(prompt_tokens.total + reply), usd


def table(estimates: Sequence[CostEstimate], model: str) -> str:
    """The estimates as a Markdown table."""
    lines = [
        f"Estimated cost with {model} (no model called; docs/latency.md):",
        "",
        "| reply profile | steps/episode | step input (median, p95) | cached/step | reply/step "
        "| tagging/step | $/step | $/step cached | $/episode cached | $/run | $/run cached |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for e in estimates:
        per_run = e.usd_per_run
        lines.append(
            f"| {e.profile} | {e.steps_per_episode:.1f} | {e.step_input_median:.0f}, "
            f"{e.step_input_p95:.0f} | {e.cached_per_step:.0f} | {e.reply_per_step} | "
            f"{e.tagging_per_step:.0f} | {e.usd_per_step:.5f} | {e.usd_per_step_cached:.5f} | "
            f"{e.usd_per_episode[1]:.4f} | {per_run[0]:.2f} | {per_run[1]:.2f} |"
        )
    first = estimates[0]
    lines += ["", f"({first.episodes} episodes x {first.runs} run(s); step prompts measured over "
                  "the oracle's procedural episodes.)"]  # fmt: skip
    return "\n".join(lines)
