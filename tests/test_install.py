"""An editable install (``pip install -e .``) finds the top-level prompts/ and runs the demo."""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.skipif(
    not (REPO / "pyproject.toml").is_file() or not (REPO / "prompts").is_dir(),
    reason="needs the repository checkout (pyproject.toml and prompts/), not an installed copy",
)


def _site_packages(prefix: Path) -> Path:
    paths = sysconfig.get_paths(vars={"base": str(prefix), "platbase": str(prefix)})
    return Path(paths["purelib"])


def test_editable_install_renders_prompts_and_runs_the_demo(tmp_path):
    """In a fresh venv, `pip install -e <repo>` renders a prompt and `fastsmartway demo` finishes."""
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    python = env_dir / ("Scripts" if os.name == "nt" else "bin") / "python"
    # the dependencies come from the test's own environment (no download, no second numba);
    # the .pth sorts after the editable install's own, so the checkout wins over any installed copy
    site = _site_packages(env_dir)
    (site / "zzz_outer_site.pth").write_text(
        "\n".join(p for p in sys.path if p.endswith("site-packages")) + "\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    subprocess.run(
        [str(python), "-m", "pip", "install", "-q", "--no-deps", "-e", str(REPO)],
        check=True,
        env=env,
        capture_output=True,
        timeout=600,
    )
    code = (
        "import fastsmartway, sys\n"
        "from fastsmartway.render import _default_template_dir\n"
        "print(fastsmartway.__file__)\n"
        "print(_default_template_dir())\n"
        "from fastsmartway import PromptLibrary, TaggingContext\n"
        "import numpy as np\n"
        "p = PromptLibrary().render_tagging(TaggingContext((np.zeros((4, 4, 3), np.uint8),)))\n"
        "print(p.phase, p.image_count)\n"
    )
    done = subprocess.run(
        [str(python), "-c", code], check=True, env=env, capture_output=True, text=True, cwd=tmp_path
    )
    package_file, templates, rendered = done.stdout.strip().splitlines()
    assert Path(package_file).resolve().is_relative_to(REPO / "src")
    assert Path(templates).resolve() == (REPO / "prompts").resolve()
    assert rendered == "tagging 1"
    demo = subprocess.run(
        [str(python), "-m", "fastsmartway.cli", "demo", "--out", str(tmp_path / "demo")],
        env=env,
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=600,
    )
    assert demo.returncode == 0, demo.stderr
    assert (tmp_path / "demo" / "trace.jsonl").is_file()
    assert "Done: " in demo.stdout
