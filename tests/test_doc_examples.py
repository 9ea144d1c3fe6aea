"""The docs-as-tests machinery (tests/doc_examples.py) collects what it should and fails when a
doc's example is wrong."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

import doc_examples
from fastsmartway.eval.scoring import Scoring

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
# fenced blocks that are not run: diagrams, file layouts, JSON, sample output
NOT_RUN = {"", "text", "json", "jsonl", "markdown", "yaml", "toml"}


def _fences(text):
    return re.findall(r"^```(\S*)\n", text, re.M)[::2]  # opening fences only (paired)


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_code_block_is_in_a_language_the_suite_runs_or_not_code(doc):
    """A ``py`` or ``shell`` block would slip past the parsers unseen: only the languages the
    suite runs, or ones that are not code, appear."""
    runs = {"python", *doc_examples.SHELL_LANGUAGES}
    assert set(_fences(doc.read_text())) <= runs | NOT_RUN


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_python_block_and_every_command_block_is_collected(doc):
    text = doc.read_text()
    python = len(re.findall(r"^```python\n", text, re.M))
    python += len(re.findall(r"^<!-- invisible-code-block: python\n", text, re.M))
    shell = sum(
        1
        for lang, body in re.findall(r"^```(\w+)\n(.*?)^```", text, re.M | re.S)
        if lang in doc_examples.SHELL_LANGUAGES and doc_examples.commands(body)
    )
    examples = list(doc_examples.DOCS.parse(doc).examples())
    assert len(examples) == python + shell


def test_markers_outputs_and_commands_are_read_as_documented():
    assert doc_examples.needs("# needs: habitat-sim\nimport x\n") == "habitat-sim"
    assert doc_examples.needs("import x\n# needs: habitat-sim\n") is None
    shown = "x = 1\nprint(x)\n# 1\n"
    assert doc_examples.expected_output(shown) == ["1"]
    assert doc_examples.expected_output("x = 1  # one\n# a comment\n") is None
    assert doc_examples.commands("pip install .\nfastsmartway eval \\\n    --episodes 5\n") == [
        "fastsmartway eval --episodes 5"
    ]


def _examples(tmp_path, body):
    doc = tmp_path / "doc.md"
    doc.write_text(body)
    document = doc_examples.DOCS.parse(doc)
    return document, list(document.examples())


def test_a_wrong_shown_output_a_raising_block_and_a_failing_command_fail(tmp_path):
    document, examples = _examples(
        tmp_path,
        "```python\nprint(1 + 1)\n# 3\n```\n\n```python\nraise ValueError('no')\n```\n\n"
        "```bash\nfastsmartway eval --episodes 0\n```\n",
    )
    doc_examples.DOCS.setup(document.namespace)
    try:
        with pytest.raises(AssertionError, match="the doc shows"):
            examples[0].evaluate()
        with pytest.raises(ValueError, match="no"):
            examples[1].evaluate()
        with pytest.raises(AssertionError, match="exited 2"):
            examples[2].evaluate()
    finally:
        doc_examples.DOCS.teardown(document.namespace)


def test_a_marked_block_is_skipped_with_what_it_needs(tmp_path):
    _, examples = _examples(tmp_path, "```python\n# needs: a Stretch\nraise SystemExit\n```\n")
    with pytest.raises(pytest.skip.Exception, match="line 1: needs: a Stretch"):
        examples[0].evaluate()


def test_the_default_rule_is_named_vlnce_and_another_is_custom():
    assert Scoring.make().protocol == "vlnce"
    assert Scoring.make(success_distance=2.5).protocol is None
    assert Scoring.make(inclusive=True).rule.name == "custom"
