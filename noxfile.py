"""Developer sessions: ``nox`` runs tests, tests without the JIT, lint and typing; ``nox -s bench`` benchmarks."""

from __future__ import annotations

import nox

nox.options.sessions = ["tests", "tests_nojit", "lint", "typing"]
nox.options.default_venv_backend = "venv"


@nox.session
def tests(session: nox.Session) -> None:
    """The test suite against the installed package (not the source tree)."""
    session.install(".[test]")
    session.run("pytest", *session.posargs)


@nox.session
def tests_nojit(session: nox.Session) -> None:
    """The test suite with NUMBA_DISABLE_JIT=1: the kernels run as plain Python, line by line."""
    session.install(".[test]")
    session.run(
        "pytest", "-p", "no:cacheprovider", *session.posargs, env={"NUMBA_DISABLE_JIT": "1"}
    )


@nox.session
def lint(session: nox.Session) -> None:
    """ruff check and ruff format --check."""
    session.install("ruff>=0.5")
    session.run("ruff", "check", "src", "tests", "benchmarks", "noxfile.py")
    session.run("ruff", "format", "--check", "src", "tests", "benchmarks", "noxfile.py")


@nox.session
def typing(session: nox.Session) -> None:
    """mypy --strict over the package."""
    session.install(".", "mypy>=1.10")
    session.run("mypy", "src/fastsmartway")


@nox.session
def bench(session: nox.Session) -> None:
    """Microbenchmarks of the describer, rendering and parsing (medians, ratios); Markdown tables."""
    session.install(".[tokens,realsense]")
    session.run("python", "benchmarks/bench_describe.py", *session.posargs)
    session.run("python", "benchmarks/bench_prompts.py", *session.posargs)
    session.run("python", "benchmarks/bench_navigator.py")
    session.run("python", "benchmarks/bench_sim.py")
    session.run("python", "benchmarks/bench_safety.py")
    session.run("python", "benchmarks/bench_latency.py")
    session.run("python", "benchmarks/bench_robots.py")
