"""The decision phases in one table: for each phase its views, template, parser, schema,
decision type, reply keys and record name (``docs/architecture.md``, "Phases in one table").

Every module that treats phases differently reads :data:`PHASES` (the navigator, the
streaming reader, the records, the agent, the baselines); none tells phases apart by their
names. A phase's one spelling is its :class:`Phase` value.
"""

from __future__ import annotations

import enum
import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from . import _checks
from .actions import OPTIONS
from .decisions import (
    DISAMBIGUATION_FIELDS,
    FRONTAL_IMAGES,
    INITIAL_FIELDS,
    STEP_FIELDS,
    DisambiguationDecision,
    InitialDecision,
    ReplyField,
    StepDecision,
    UpdatedHistory,
    fields_asked,
    parse_disambiguation,
    parse_initial,
    parse_step,
    reply_schema,
)
from .errors import InvalidInputError

__all__ = [
    "PHASES",
    "TAGGING",
    "Decision",
    "Phase",
    "PhaseSpec",
    "ReplyRules",
    "phase_named",
    "reply_keys",
    "spec_of",
]

Decision = InitialDecision | StepDecision | DisambiguationDecision

TAGGING = "tagging"
"""The ``Prompt.phase`` of the MLLM tagger's prompt: a prompt, but no decision phase."""


class Phase(str, enum.Enum):
    """What the next decision is about (``DONE``: nothing; the episode is over)."""

    INITIAL = "initial"
    STEP = "step"
    DISAMBIGUATION = "disambiguation"
    DONE = "done"


_LEGACY_NAMES = {"disambiguate": Phase.DISAMBIGUATION}
"""Names written by older trace formats (``fastsmartway-trace/2`` spelled it "disambiguate")."""


def phase_named(name: Any, *, legacy: bool = False) -> Phase:
    """The decision phase called ``name`` (a :class:`Phase` or its value; with ``legacy``, also
    the spellings of older trace formats).

    Raises:
        InvalidInputError: not a decision phase (``"done"`` and ``"tagging"`` are not).
    """
    if isinstance(name, Phase) and name is not Phase.DONE:
        return name
    if legacy and name in _LEGACY_NAMES:
        return _LEGACY_NAMES[name]
    try:
        phase = Phase(name)
    except ValueError:
        phase = Phase.DONE
    if phase is Phase.DONE:
        names = ", ".join(repr(p.value) for p in PHASES)
        raise InvalidInputError(f"phase: expected one of {names}, got {name!r}")
    return phase


@dataclass(frozen=True, slots=True)
class ReplyRules:
    """What a reply is judged against: what was shown and asked.

    Attributes:
        n_images: the images shown (Selected Image is 1..n_images).
        options: the step's offered option letters.
        fpbr: Future-Past Bidirectional Reasoning on (the step's Prediction).
        disambiguation: the step's Confuse key is asked for.
        lean: the lean reply profile (Instruction Progress lists only the subgoals that
            changed, maybe none); only phases with ``profiled`` honour it.
    """

    n_images: int
    options: str = OPTIONS
    fpbr: bool = True
    disambiguation: bool = True
    lean: bool = False

    def __post_init__(self) -> None:
        _checks.positive_int("ReplyRules.n_images", self.n_images)
        _checks.letters("ReplyRules.options", self.options, OPTIONS)
        for name in ("fpbr", "disambiguation", "lean"):
            _checks.boolean(f"ReplyRules.{name}", getattr(self, name))


def _initial_history(decision: Any) -> UpdatedHistory:
    return UpdatedHistory(
        trajectory_summary=decision.trajectory_summary,
        instruction_progress=decision.instruction_progress,
    )


def _updated_history(decision: Any) -> UpdatedHistory:
    history: UpdatedHistory = decision.updated_history
    return history


@dataclass(frozen=True, slots=True)
class PhaseSpec:
    """Everything that differs between decision phases.

    Attributes:
        phase: the phase (its value is the name in records, prompts and traces).
        panorama: observed at the panorama's yaws (else the three frontal yaws).
        template: the Jinja template that renders its prompt.
        decision_type: the parsed reply's type.
        profiled: the reply profile (``"lean"``) applies to it.
        fields: the reply's keys, one list (``decisions.INITIAL_FIELDS``, ...): the reply keys,
            the action and history keys and the JSON Schema all derive from it, and the typed
            decision model is checked against it at import.
        schema_name: the JSON Schema's ``name``.
    """

    phase: Phase
    panorama: bool
    template: str
    decision_type: type[Decision]
    profiled: bool
    fields: tuple[ReplyField, ...]
    schema_name: str
    _parse: Callable[[str, ReplyRules], Decision]
    _history: Callable[[Any], UpdatedHistory]

    @property
    def name(self) -> str:
        """The phase's one spelling (records, prompts, traces)."""
        return self.phase.value

    @property
    def images(self) -> int:
        """The images a reply of this phase is judged against by default: the frontal step's
        three (``decisions.FRONTAL_IMAGES``), a panorama's twelve."""
        return 12 if self.panorama else FRONTAL_IMAGES

    @property
    def history_keys(self) -> tuple[str, ...]:
        """The reply keys that carry the history, not the action."""
        return tuple(f.key for f in self.fields if f.history)

    def _asked(self, rules: ReplyRules) -> tuple[ReplyField, ...]:
        return fields_asked(self.fields, fpbr=rules.fpbr, disambiguation=rules.disambiguation)

    def reply_keys(self, rules: ReplyRules) -> tuple[str, ...]:
        """The reply's top-level keys, in the order the prompt asks for them."""
        return tuple(f.key for f in self._asked(rules))

    def action_keys(self, rules: ReplyRules) -> tuple[str, ...]:
        """The keys that decide the motion: every key before the history keys."""
        return tuple(f.key for f in self._asked(rules) if not f.history)

    def parse(self, text: str, rules: ReplyRules) -> Decision:
        """The reply parsed strictly against ``rules``.

        Raises:
            DecisionParseError: with ``.raw`` and ``.problems``.
        """
        return self._parse(text, rules)

    def restore(self, data: Mapping[str, Any]) -> Decision:
        """A decision from its JSON form (a record read back, a merged early action): judged
        with the rules its keys show (Prediction: FPBR on, Confuse: Disambiguation on), any
        image number, and the lean profile's empty progress allowed where it applies; the
        parser judged it against what was asked when it was first made.

        Raises:
            DecisionParseError: not a valid decision of this phase.
        """
        rules = ReplyRules(
            1000, fpbr="Prediction" in data, disambiguation="Confuse" in data, lean=self.profiled
        )
        return self._parse(json.dumps(dict(data)), rules)

    def schema(self, rules: ReplyRules) -> dict[str, Any]:
        """The ``json_schema`` entry of ``response_format`` for the reply."""
        return reply_schema(self.schema_name, self._asked(rules), rules.n_images, rules.options)

    def history(self, decision: Decision) -> UpdatedHistory:
        """The history the decision carries, as the reply gave it (before any lean merge)."""
        return self._history(decision)

    def placeholder(self, action: Mapping[str, Any]) -> dict[str, Any]:
        """``action`` (the action keys' values) completed with a placeholder history, so that
        the action can be validated before the history has streamed in."""
        progress = [{"Subgoal": "(not yet received)", "Status": "Not Started"}]
        history = {"Trajectory Summary": "(not yet received)", "Instruction Progress": progress}
        if "Updated History" in self.history_keys:
            return {**action, "Updated History": history}
        return {**action, **history}


PHASES: Mapping[Phase, PhaseSpec] = MappingProxyType(
    {
        Phase.INITIAL: PhaseSpec(
            Phase.INITIAL, True, "initial.j2", InitialDecision, False, INITIAL_FIELDS,
            "initial_decision", lambda text, r: parse_initial(text, n_images=r.n_images),
            _initial_history,
        ),
        Phase.STEP: PhaseSpec(
            Phase.STEP, False, "step.j2", StepDecision, True, STEP_FIELDS, "step_decision",
            lambda text, r: parse_step(
                text, options=r.options, fpbr=r.fpbr, disambiguation=r.disambiguation,
                lean=r.lean,
            ),
            _updated_history,
        ),
        Phase.DISAMBIGUATION: PhaseSpec(
            Phase.DISAMBIGUATION, True, "disambiguation.j2", DisambiguationDecision, False,
            DISAMBIGUATION_FIELDS, "disambiguation_decision",
            lambda text, r: parse_disambiguation(text, n_images=r.n_images), _updated_history,
        ),
    }
)  # fmt: skip


def spec_of(decision: Decision) -> PhaseSpec:
    """The phase a parsed decision belongs to.

    Raises:
        InvalidInputError: not a decision.
    """
    for spec in PHASES.values():
        if type(decision) is spec.decision_type:
            return spec
    raise InvalidInputError(f"decision: expected a parsed decision, got {type(decision).__name__}")


def reply_keys(
    phase: Phase | str, *, fpbr: bool = True, disambiguation: bool = True
) -> tuple[str, ...]:
    """The top-level keys of a reply of ``phase``, in the order the prompts ask for them.

    The step's ``Prediction`` is there only with FPBR and ``Confuse`` only with
    Disambiguation (``docs/design.md``, "Replies").

    Raises:
        InvalidInputError: an unknown phase.
    """
    spec = PHASES[phase_named(phase)]
    return spec.reply_keys(ReplyRules(1, fpbr=bool(fpbr), disambiguation=bool(disambiguation)))
