"""The README's Python examples run as written, against the real binary, so they cannot
silently break: every ```python block of clients/python/README.md, in order, in one
namespace (a later block may use what an earlier one made, as a reader running them one
after another would), against a fresh `firl serve` of its own. Two substitutions only: the
default address "127.0.0.1:50051" becomes the test server's, and
`client.fit("...")` loses its tqdm bar (progress=False). A block that imports torch or
stable_baselines3 is skipped where they are not installed (CI); no later block may use
what it made (that would fail here with a NameError). A `<!-- prints: TEXT -->` line right
after a block is checked: TEXT must be in what the block printed."""

from __future__ import annotations

import contextlib
import importlib.util
import io
import re
from pathlib import Path

import pytest

from conftest import Server

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCK = re.compile(r"```python\n(.*?)```\n(?:<!-- prints: (.*?) -->\n)?", re.S)
OPTIONAL = ("torch", "stable_baselines3")


def blocks() -> list[tuple[int, str, str | None]]:
    text = README.read_text()
    return [
        (text[: m.start()].count("\n") + 1, m.group(1), m.group(2)) for m in BLOCK.finditer(text)
    ]


def needs(code: str) -> list[str]:
    return [m for m in OPTIONAL if re.search(rf"^\s*(from|import) {m}\b", code, re.M)]


@pytest.fixture(scope="module")
def readme_server(tmp_path_factory):
    s = Server(tmp_path_factory.mktemp("readme") / "data")
    yield s
    s.stop()


def test_the_readme_has_examples():
    found = blocks()
    assert len(found) >= 4, [line for line, *_ in found]
    assert all(printed for _, _, printed in found), "each example says what it prints"


def test_the_readme_examples_run(readme_server):
    namespace: dict[str, object] = {"__name__": "readme"}
    skipped = []
    for line, code, printed in blocks():
        missing = [m for m in needs(code) if importlib.util.find_spec(m) is None]
        if missing:
            skipped.append((line, missing))
            continue
        source = code.replace("127.0.0.1:50051", readme_server.address)
        source = re.sub(r"client\.fit\((\"[^\"]*\")\)", r"client.fit(\1, progress=False)", source)
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            exec(compile(source, f"{README}:{line}", "exec"), namespace)
        if printed is not None:
            assert printed in out.getvalue(), f"README line {line} printed {out.getvalue()!r}"
    for line, missing in skipped:
        print(f"README line {line}: skipped, needs {', '.join(missing)}")
