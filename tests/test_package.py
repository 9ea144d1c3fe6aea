"""The installed package: its public names, what importing it does, and the files it ships."""

from __future__ import annotations

import os
import subprocess
import sys
from importlib import resources

import fastsmartway

PUBLIC = [
    "ACTION_OPTIONS",
    "MLLM",
    "AgentConfig",
    "AuthenticationError",
    "BadResponseError",
    "Clamp",
    "ColumnScan",
    "Completion",
    "DatasetError",
    "DecisionParseError",
    "DescriberConfig",
    "Direction",
    "DisambiguationContext",
    "DisambiguationDecision",
    "Environment",
    "Episode",
    "EpisodeResult",
    "EpisodeRow",
    "Failure",
    "FastSmartWayError",
    "ImagePart",
    "InitialContext",
    "InitialDecision",
    "Intrinsics",
    "InvalidInputError",
    "MLLMConnectionError",
    "MLLMError",
    "MLLMTagger",
    "MLLMTimeoutError",
    "Message",
    "MotionResult",
    "Move",
    "NavigationError",
    "Navigator",
    "NoTagger",
    "Observation",
    "OpenAIChat",
    "Phase",
    "Pose",
    "PoseReporter",
    "Prompt",
    "PromptLibrary",
    "RateLimitError",
    "RecordingMLLM",
    "ReplayMLLM",
    "ReplayMissError",
    "Report",
    "RequestRejectedError",
    "RetriesExhaustedError",
    "RetryPolicy",
    "Robot",
    "Sensor",
    "ServerError",
    "SpatialDescription",
    "StageTimings",
    "State",
    "StepContext",
    "StepDecision",
    "StepRecord",
    "Stop",
    "Subgoal",
    "Tagger",
    "TaggingContext",
    "TemplateError",
    "TextPart",
    "Trace",
    "TraceError",
    "TraceWriter",
    "Transition",
    "UpdatedHistory",
    "Usage",
    "View",
    "column_distances",
    "describe_frontal",
    "describe_panorama",
    "direction_label",
    "disambiguation_schema",
    "encode_jpeg",
    "evaluate",
    "initial_schema",
    "load_r2r_ce",
    "parse_disambiguation",
    "parse_initial",
    "parse_step",
    "read_trace",
    "reask",
    "run_episode",
    "spatial_sentence",
    "step_schema",
    "transition",
    "warmup",
]


def test_public_names_are_pinned_and_sorted():
    """__all__ is exactly the documented surface (constants, classes, functions; each sorted)."""
    assert fastsmartway.__all__ == PUBLIC
    assert len(set(PUBLIC)) == len(PUBLIC)
    for name in PUBLIC:
        assert getattr(fastsmartway, name) is not None


def _run(code: str) -> str:
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    )
    return done.stdout.strip()


def test_import_compiles_nothing():
    """After a bare import no kernel has a compiled signature; warmup() compiles (or loads) them."""
    code = (
        "import fastsmartway, fastsmartway._kernels as k\n"
        "names = ['scan_columns', 'frontal_bins', 'panorama_bins']\n"
        "print(sum(len(getattr(k, n).signatures) for n in names))\n"
        "fastsmartway.warmup()\n"
        "print(all(getattr(k, n).signatures for n in names))\n"
    )
    assert _run(code).split() == ["0", "True"]


def test_import_is_light_and_lazy():
    """A bare import loads neither jinja2 nor pydantic; the first prompt name loads them."""
    code = (
        "import sys, fastsmartway\n"
        "print('jinja2' in sys.modules, 'pydantic' in sys.modules)\n"
        "fastsmartway.PromptLibrary\n"
        "print('jinja2' in sys.modules, 'pydantic' in sys.modules)\n"
    )
    assert _run(code).splitlines() == ["False False", "True True"]


def test_unknown_attribute_is_an_attribute_error():
    """A misspelt name fails like any module attribute."""
    import pytest

    with pytest.raises(AttributeError, match="describe_frontall"):
        fastsmartway.describe_frontall  # noqa: B018


def test_installed_package_ships_prompts_and_py_typed():
    """The package under test is the built one: prompts/ is inside it as package data, with py.typed."""
    package = resources.files("fastsmartway")
    assert package.joinpath("prompts").is_dir()
    assert package.joinpath("py.typed").is_file()
    for name in ("task.j2", "initial.j2", "step.j2", "disambiguation.j2", "tagging.j2", "reask.j2"):
        assert package.joinpath("prompts", name).is_file(), name


def test_version_is_known():
    """The installed distribution reports its version."""
    assert fastsmartway.__version__[0].isdigit()
