"""The reusable wiring of a model, a tagger, an environment and a navigator: what ``demo``,
``eval`` and a library user's evaluation share (``docs/evaluation.md``, "The runner").

``NavigatorFactory(...)(env)`` builds one navigator for an environment that has been reset to
its episode; ``evaluate(..., make_navigator=NavigatorFactory(...))`` runs it on every episode.
"""

from __future__ import annotations

import functools
import zlib
from typing import TYPE_CHECKING, Any

from .errors import InvalidInputError

if TYPE_CHECKING:
    from .navigator import Navigator

__all__ = ["MLLM_CHOICES", "TAGGER_CHOICES", "NavigatorFactory", "ram_tagger"]

MLLM_CHOICES = ("oracle", "follower", "random", "openai")
"""The models a factory builds: the privileged oracle (the built-in simulator only), the
rule-based follower that reads only the prompts, the seeded random baseline, an ``OpenAIChat`` from the environment (``OPENAI_*``, ``FASTSMARTWAY_*``)."""
TAGGER_CHOICES = ("auto", "none", "mllm", "ram")
"""The taggers: ``auto`` (the simulator's ground truth; the MLLM elsewhere when a real one
answers), none, the MLLM, RAM (with its weights)."""


@functools.lru_cache(maxsize=2)
def ram_tagger(weights: str, variant: str) -> Any:
    """RAM, loaded once per process and weights (episodes and workers reuse it).

    Raises:
        InvalidInputError: the package or the weights are missing.
    """
    from .tagger import RAMTagger

    return RAMTagger.load(weights, variant=variant)


class NavigatorFactory:
    """Builds a :class:`~fastsmartway.Navigator` for an environment (picklable, for process
    pools).

    The built-in simulator's environment (it has a ``simulator``) drives the navigator with
    its world as sensor and robot and tags with the ground truth; any other environment
    (habitat) is its own sensor and robot, tagged by the MLLM when a real one answers. A
    client it makes is owned by the navigator, which closes it in ``close()``.

    Args:
        mllm: one of :data:`MLLM_CHOICES`.
        config: the agent's :class:`~fastsmartway.AgentConfig`.
        openai: keyword arguments of ``OpenAIChat.from_env`` (``model``, ``base_url``, ...).
        tagger: one of :data:`TAGGER_CHOICES`; ``ram`` needs ``ram=(weights, variant)``.
        order: the prompt library's order (``"paper"`` or ``"cache_friendly"``).
        keep_images: keep each prompt's images beside the trace.
        navigator: further keyword arguments of ``Navigator`` (its scheduling settings,
            ``decision_timeout_s``, ...).

    Raises:
        InvalidInputError: an unknown choice (at construction); the oracle outside the built-in
            simulator, ``tagger="mllm"`` without a real MLLM (when called).
    """

    def __init__(
        self,
        mllm: str,
        config: Any,
        openai: dict[str, Any] | None = None,
        tagger: str = "auto",
        ram: tuple[str, str] | None = None,
        order: str = "paper",
        keep_images: bool = False,
        **navigator: Any,
    ) -> None:
        if mllm not in MLLM_CHOICES:
            raise InvalidInputError(f"mllm: expected one of {MLLM_CHOICES}, got {mllm!r}")
        if tagger not in TAGGER_CHOICES:
            raise InvalidInputError(f"tagger: expected one of {TAGGER_CHOICES}, got {tagger!r}")
        if tagger == "ram" and ram is None:
            raise InvalidInputError("tagger 'ram' needs ram=(weights path, variant)")
        self.mllm, self.config, self.openai = mllm, config, dict(openai or {})
        self.tagger, self.ram, self.order = tagger, ram, order
        self.keep_images = keep_images
        self.navigator = navigator

    def _tagger(self, world: Any, model: Any) -> Any:
        from .sim import GroundTruthTagger

        if self.tagger == "none":
            return None
        if self.tagger == "ram":
            assert self.ram is not None
            return ram_tagger(*self.ram)
        if self.tagger == "mllm" or (self.tagger == "auto" and world is None):
            if self.mllm != "openai":
                if self.tagger == "mllm":
                    raise InvalidInputError("--tagger mllm needs a real MLLM (--mllm openai)")
                return None
            from .tagger import MLLMTagger

            return MLLMTagger(model)
        return GroundTruthTagger(world)

    def _model(self, world: Any, episode: Any) -> Any:
        from .sim import FollowerMLLM, OracleMLLM, RandomMLLM

        if self.mllm == "oracle":
            if world is None:
                raise InvalidInputError(
                    "the oracle reads the built-in simulator's map: not this environment"
                )
            return OracleMLLM(world)
        if self.mllm == "follower":
            return FollowerMLLM()
        if self.mllm == "random":
            # CRC32, not hash(): string hashing is salted per process, so runs would differ
            return RandomMLLM(seed=zlib.crc32(str(episode.episode_id).encode()))
        from .client import OpenAIChat

        return OpenAIChat.from_env(**self.openai)

    def __call__(self, env: Any) -> Navigator:
        from .navigator import Navigator
        from .render import PromptLibrary

        world = getattr(env, "simulator", None)
        episode = (world or env).episode
        model = self._model(world, episode)
        tagger = self._tagger(world, model)
        body = env if world is None else world
        return Navigator(
            model, body, body, tagger=tagger, config=self.config,
            library=PromptLibrary(order=self.order), keep_images=self.keep_images,
            # this episode's client: closed with its navigator
            owned=(model,) if self.mllm == "openai" else (), **self.navigator,
        )  # fmt: skip
