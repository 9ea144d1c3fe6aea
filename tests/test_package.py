"""The installed package: its public names, what importing it does, and the files it ships."""

from __future__ import annotations

import os
import subprocess
import sys
from importlib import resources

import fastsmartway

PUBLIC = [
    "MLLM",
    "AgentConfig",
    "AuthenticationError",
    "BadResponseError",
    "ColumnScan",
    "Command",
    "Completion",
    "CompletionStream",
    "DecisionParseError",
    "DecisionTimeoutError",
    "DescriberConfig",
    "Direction",
    "DisambiguationDecision",
    "Episode",
    "EpisodeResult",
    "FastSmartWayError",
    "GuardDecision",
    "ImagePart",
    "InitialDecision",
    "Interruptible",
    "Intrinsics",
    "InvalidInputError",
    "MLLMConnectionError",
    "MLLMError",
    "MLLMTagger",
    "MLLMTimeoutError",
    "Message",
    "MotionGuard",
    "MotionResult",
    "Move",
    "NavigationError",
    "Navigator",
    "NoTagger",
    "ObstacleScan",
    "OpenAIChat",
    "Phase",
    "Pose",
    "PoseReporter",
    "Prompt",
    "PromptLibrary",
    "RateLimitError",
    "RequestRejectedError",
    "RetriesExhaustedError",
    "RetryPolicy",
    "Robot",
    "RobotError",
    "Scheduling",
    "Sensor",
    "ServerError",
    "SimulatorError",
    "SpatialDescription",
    "StageTimings",
    "StepDecision",
    "StepRecord",
    "Stop",
    "StreamingMLLM",
    "Tagger",
    "TemplateError",
    "TextPart",
    "TraceError",
    "Usage",
    "View",
    "column_distances",
    "describe_frontal",
    "describe_panorama",
    "encode_jpeg",
    "read_trace",
    "scan_obstacles",
    "warmup",
    "wrap_deg",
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


def test_the_root_is_the_robot_stacks_surface_and_old_names_warn():
    """At most 70 names at the root; each name the root exported before 0.3 and serves from its
    module now still works from the root for one release, with a DeprecationWarning naming its
    home, and is the same object as there."""
    import importlib
    import warnings

    assert len(fastsmartway.__all__) <= 70
    moved = fastsmartway._MOVED
    assert len(moved) == 43
    assert moved["evaluate"] == "eval"
    assert moved["parse_step"] == "decisions"
    assert moved["ReplyReader"] == "reader"
    for name, module in moved.items():
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            value = getattr(fastsmartway, name)
        assert value is getattr(importlib.import_module(f"fastsmartway.{module}"), name)
        assert [w.category for w in caught] == [DeprecationWarning], name
        assert f"fastsmartway.{module}" in str(caught[0].message)
        assert name not in fastsmartway.__all__


def test_unknown_attribute_is_an_attribute_error():
    """A misspelt name fails like any module attribute."""
    import pytest

    with pytest.raises(AttributeError, match="describe_frontall"):
        fastsmartway.describe_frontall  # noqa: B018


def test_installed_package_finds_its_prompts_and_ships_py_typed():
    """Wheel or editable install: the package's template folder holds every template; py.typed ships."""
    from fastsmartway.render import _default_template_dir

    package = resources.files("fastsmartway")
    assert package.joinpath("py.typed").is_file()
    folder = _default_template_dir()
    for name in ("task.j2", "initial.j2", "step.j2", "disambiguation.j2", "tagging.j2", "reask.j2"):
        assert os.path.isfile(os.path.join(folder, name)), name


def test_version_is_known():
    """The installed distribution reports its version."""
    assert fastsmartway.__version__[0].isdigit()


def test_the_api_stub_is_read_as_python_reads_it():
    """__init__.py's scan of __init__.pyi finds exactly the names an ast parse of the stub finds."""
    import ast
    from pathlib import Path

    stub = Path(fastsmartway.__file__).with_name("__init__.pyi").read_text(encoding="utf-8")
    parsed = {
        alias.asname: node.module
        for node in ast.parse(stub).body
        if isinstance(node, ast.ImportFrom) and node.module != "_version"
        for alias in node.names
    }
    assert all(alias for alias in parsed)  # every name re-exported explicitly ("name as name")
    assert parsed == fastsmartway._MODULE_OF
    assert sorted(fastsmartway.__all__) == sorted(parsed)


def test_the_version_needs_no_package_metadata():
    """__version__ comes from _version.py; no module of the package reads distribution metadata."""
    from pathlib import Path

    package = Path(fastsmartway.__file__).parent
    readers = [
        str(path.relative_to(package))
        for path in package.rglob("*.py")
        if "importlib.metadata" in path.read_text(encoding="utf-8")
        or "from importlib import metadata" in path.read_text(encoding="utf-8")
    ]
    assert readers == []
    assert fastsmartway.__version__ == fastsmartway._version.__version__
    assert fastsmartway.__version__[0].isdigit()
