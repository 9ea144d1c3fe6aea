"""The docs' examples (README.md, docs/*.md) collected as tests: see tests/doc_examples.py."""

from doc_examples import pytest_collect_file  # noqa: F401 - the hook pytest looks for
