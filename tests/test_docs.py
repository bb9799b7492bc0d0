"""Docstring examples and README code blocks run as written."""

from __future__ import annotations

import doctest
import importlib
import os
import pathlib
import pkgutil
import re

import pytest

import torchhdr

REPO = pathlib.Path(__file__).resolve().parents[1]
MODULES = sorted(
    m.name for m in pkgutil.walk_packages(torchhdr.__path__, prefix="torchhdr.") if not m.name.endswith("__main__")
)


@pytest.mark.parametrize("name", MODULES)
def test_doctests(name):
    mod = importlib.import_module(name)
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    import torch

    for test in finder.find(mod, name, globs={"torch": torch, **vars(mod)}):
        runner.run(test)
    res = runner.summarize(verbose=False)
    assert res.failed == 0, f"{name}: {res.failed} doctest(s) failed"


def test_readme_python_blocks(tmp_path, data_dir):
    text = (REPO / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "README has no python examples"
    cwd = os.getcwd()
    os.chdir(REPO)
    try:
        ns: dict = {}
        for block in blocks:
            code = block.replace('write_exr("memorial.exr"', f'write_exr("{tmp_path / "memorial.exr"}"')
            exec(compile(code, "README.md", "exec"), ns)  # noqa: S102 - our own README
    finally:
        os.chdir(cwd)
    assert (tmp_path / "memorial.exr").exists()
