"""The installed package: its public names, what importing it does, and the files it ships."""

from __future__ import annotations

import os
import subprocess
import sys
from importlib import resources

import fastsmartway

PUBLIC = [
    "ColumnScan",
    "DescriberConfig",
    "Direction",
    "FastSmartWayError",
    "Intrinsics",
    "InvalidInputError",
    "SpatialDescription",
    "View",
    "column_distances",
    "describe_frontal",
    "describe_panorama",
    "direction_label",
    "spatial_sentence",
    "warmup",
]


def test_public_names_are_pinned_and_sorted():
    """__all__ is exactly the documented surface, sorted, and every name resolves."""
    assert fastsmartway.__all__ == PUBLIC
    assert sorted(fastsmartway.__all__) == fastsmartway.__all__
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


def test_installed_package_ships_prompts_and_py_typed():
    """The package under test is the built one: prompts/ is inside it as package data, with py.typed."""
    package = resources.files("fastsmartway")
    assert package.joinpath("prompts").is_dir()
    assert package.joinpath("py.typed").is_file()


def test_version_is_known():
    """The installed distribution reports its version."""
    assert fastsmartway.__version__[0].isdigit()
