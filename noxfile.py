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


# the tests of the numba kernels (describer, clearance, metrics), the same list `.ci/run` runs
# with the JIT off; the rest of the suite exercises them compiled
KERNEL_TESTS = (
    "tests/test_describe_analytic.py",
    "tests/test_describe_properties.py",
    "tests/test_describe_wording.py",
    "tests/test_inputs.py",
    "tests/test_metrics.py",
    "tests/test_safety.py",
)


@nox.session
def tests_nojit(session: nox.Session) -> None:
    """The kernels' tests with NUMBA_DISABLE_JIT=1: the kernels run as plain Python, line by
    line (``nox -s tests_nojit -- tests`` runs the whole suite so, which takes long: the
    simulator's ray caster then runs in Python)."""
    session.install(".[test]")
    session.run(
        "pytest", "-p", "no:cacheprovider", *(session.posargs or KERNEL_TESTS),
        env={"NUMBA_DISABLE_JIT": "1"},
    )  # fmt: skip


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
    session.install("pytest")  # bench_step.py drives the tests' timed Stretch stand-in
    session.run("python", "benchmarks/bench_step.py")
    session.run("python", "benchmarks/bench_ratelimit.py")  # 8 workers against a TPM limit
    session.run("python", "benchmarks/cap_overshoot.py")  # the cap's bound
