"""Every link and every file or module the README, docs/ and the tutorial's text name exists.

Checked: Markdown links and images (a relative target must exist; a ``#anchor`` into a Markdown
file must be one of its headings), repository paths in backticks (``drake_etnmpc/…``,
``tests/…``, ``docs/…``, …, and sub-package paths such as ``nmpc/trigger.py``, relative to
``drake_etnmpc/``), bare test file names (``test_plant.py``, anywhere under ``tests/``) and dotted
names (``drake_etnmpc.plant.configure_simulator``: an importable module, then attributes).
"""
import importlib
import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = "drake_etnmpc"
TOP_DIRS = ("drake_etnmpc", "tests", "docs", "diagrams", "benchmarks", "notebooks", ".ci")
SUBPACKAGES = ("core", "config", "plant", "control", "nmpc", "analysis")

LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
CODE = re.compile(r"`([^`\n]+)`")
FENCE = re.compile(r"^```.*?^```", re.S | re.M)


def documents():
    """(name, Markdown text) of the README, every page of docs/ and the tutorial's text cells."""
    out = [("README.md", (ROOT / "README.md").read_text(encoding="utf-8"))]
    out += [(f"docs/{p.name}", p.read_text(encoding="utf-8")) for p in sorted((ROOT / "docs").glob("*.md"))]
    nb = json.loads((ROOT / "notebooks" / "tutorial.ipynb").read_text(encoding="utf-8"))
    cells = ["".join(c["source"]) for c in nb["cells"] if c["cell_type"] == "markdown"]
    out.append(("notebooks/tutorial.ipynb", "\n\n".join(cells)))
    return out


def slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading."""
    text = re.sub(r"`|\*\*?", "", heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(path: Path) -> set[str]:
    text = FENCE.sub("", path.read_text(encoding="utf-8"))
    return {slug(m.group(1)) for m in re.finditer(r"^#{1,6}\s+(.+?)\s*$", text, re.M)}


def broken_links(name: str, text: str) -> list[str]:
    base = (ROOT / name).parent
    bad = []
    for target in LINK.findall(FENCE.sub("", text)):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
            continue
        file, _, anchor = target.partition("#")
        path = (base / file).resolve() if file else ROOT / name
        if not path.exists():
            bad.append(f"{name}: link {target!r}: {path.relative_to(ROOT) if ROOT in path.parents else path} "
                       "does not exist")
        elif anchor and path.suffix == ".md" and anchor not in anchors(path):
            bad.append(f"{name}: link {target!r}: no heading #{anchor} in {path.name}")
    return bad


def _attribute_path_exists(dotted: str) -> bool:
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for attr in parts[cut:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


def missing_names(name: str, text: str) -> list[str]:
    """Files and modules named in backticks (in the prose and in code blocks alike) that do not exist."""
    bad = []
    tests = {p.name for p in (ROOT / "tests").rglob("test_*.py")}
    for token in CODE.findall(text):
        token = token.strip().rstrip(".,;:")
        for word in re.split(r"[\s()\[\],=]+", token):
            word = word.rstrip(".,;:")
            path = word.split("::")[0]
            if path.startswith(tuple(d + "/" for d in TOP_DIRS)) and re.fullmatch(r"[\w./-]+", path):
                if not (ROOT / path).exists():
                    bad.append(f"{name}: `{word}` does not exist")
            elif path.startswith(tuple(d + "/" for d in SUBPACKAGES)) and re.fullmatch(r"[\w./-]+\.(py|toml)", path):
                if not (ROOT / PACKAGE / path).exists():
                    bad.append(f"{name}: `{word}` (in {PACKAGE}/) does not exist")
            elif re.fullmatch(r"test_\w+\.py", path):
                if path not in tests:
                    bad.append(f"{name}: `{word}` is no test file under tests/")
            elif re.fullmatch(rf"{PACKAGE}(\.\w+)+", word):
                if not _attribute_path_exists(word):
                    bad.append(f"{name}: `{word}` is no module or attribute")
    return bad


@pytest.mark.parametrize("name,text", documents(), ids=[n for n, _ in documents()])
def test_every_link_resolves(name, text):
    bad = broken_links(name, text)
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("name,text", documents(), ids=[n for n, _ in documents()])
def test_every_named_file_and_module_exists(name, text):
    bad = missing_names(name, text)
    assert not bad, "\n".join(bad)


def test_the_checks_see_what_they_are_for():
    """The checks find a broken link, a heading that is not there, a moved module and file."""
    assert broken_links("README.md", "[x](docs/no-such-page.md)")
    assert broken_links("README.md", "[x](docs/DESIGN.md#no-such-heading)")
    assert not broken_links("README.md", "[x](docs/DESIGN.md) [y](https://drake.mit.edu)")
    assert missing_names("README.md", "`drake_etnmpc/trigger.py`")
    assert missing_names("README.md", "`nmpc/no_such_module.py`")
    assert missing_names("README.md", "`test_no_such_thing.py`")
    assert missing_names("README.md", "`drake_etnmpc.trigger`")
    assert not missing_names("README.md", "`drake_etnmpc/nmpc/trigger.py` `drake_etnmpc.plant.configure_simulator`")
