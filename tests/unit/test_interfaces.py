"""docs/INTERFACES.md is generated from the code (drake_etnmpc/analysis/interfaces.py) and current."""
from pathlib import Path

from drake_etnmpc.analysis.interfaces import interfaces_markdown

ROOT = Path(__file__).resolve().parents[2]
REGENERATE = "python -m drake_etnmpc.analysis.interfaces docs/INTERFACES.md"


def test_interfaces_page_is_current():
    path = ROOT / "docs" / "INTERFACES.md"
    assert path.is_file(), f"{path} missing: run {REGENERATE}"
    assert path.read_text(encoding="utf-8") == interfaces_markdown(), f"{path} is out of date: run {REGENERATE}"


def test_interfaces_page_follows_the_code():
    """The page is read from the code: a system's ports and wiring from the built diagram, a
    public name's signature from the function itself."""
    text = interfaces_markdown()
    assert "- **`allocator`** (`drake_etnmpc.control.allocation.TensionAllocator`" in text
    assert "`wrench` (6) ← nmpc `wrench`" in text  # the ET-NMPC diagram's allocator input
    assert "`wrench` (6) → allocator `wrench`" in text  # the plan channel, inserted before the allocator
    assert "- `make_simulator(diagram, scenario: Scenario) -> Simulator`" in text
    assert "- **`quad_{i}_thrust_limiter`**" in text and "- **`wind`**" in text
