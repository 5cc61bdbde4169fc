"""The README's Python example runs as written, with a short duration.

The first ```python block of README.md is executed with every numeric ``duration=`` and
``AdvanceTo(<number>)`` replaced by ``SHORT`` seconds, in a temporary working directory (so its
``out/`` lands there) with every quoted ``out/...`` path pointed into it.
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[2] / "README.md"
SHORT = 0.5  # s
NUMBER = r"[0-9]+(?:\.[0-9]*)?(?:[eE][-+]?[0-9]+)?"


def readme_python_example(text: str) -> str:
    """The first fenced ```python block of the README's text; a clear failure when there is none."""
    found = re.search(r"^```python[ \t]*\n(.*?)^```", text, flags=re.S | re.M)
    if found is None:
        pytest.fail(f"{README.name} has no ```python block: the Python example this test runs is missing")
    return found.group(1)


def shortened(code: str, out: Path) -> tuple[str, int, int]:
    """``code`` with its durations and AdvanceTo times set to SHORT and its out/ paths moved to
    ``out``; also the number of ``duration=`` and ``AdvanceTo`` replacements."""
    code, n_duration = re.subn(rf"\bduration\s*=\s*{NUMBER}", f"duration={SHORT}", code)
    code, n_advance = re.subn(rf"\bAdvanceTo\(\s*{NUMBER}\s*\)", f"AdvanceTo({SHORT})", code)
    code = re.sub(r"""(["'])out(?:/([^"']*))?\1""", lambda m: repr(str(out / (m.group(2) or ""))), code)
    return code, n_duration, n_advance


def test_the_shortening_replaces_every_duration_and_advance_to(tmp_path):
    code = ('r = simulate(s, controller="etnmpc", duration=15.0)\nr2 = simulate(s, duration = 2e1)\n'
            "r.save('out/')\nr.save(\"out/run2\")\nx = 'outline'\nsim.AdvanceTo(15.0)\nsim.AdvanceTo( 3 )\nsim.AdvanceTo(t_end)\n")
    new, n_duration, n_advance = shortened(code, tmp_path)
    assert (n_duration, n_advance) == (2, 2)
    assert new.count(f"duration={SHORT}") == 2 and new.count(f"AdvanceTo({SHORT})") == 2
    assert "AdvanceTo(t_end)" in new  # not a number: left alone
    assert repr(str(tmp_path)) in new and repr(str(tmp_path / "run2")) in new and "'out/'" not in new
    assert "'outline'" in new
    with pytest.raises(pytest.fail.Exception, match="no ```python block"):
        readme_python_example("# title\n```bash\npytest\n```\n")


def test_the_readme_python_example_runs(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    original = readme_python_example(README.read_text(encoding="utf-8"))
    out = tmp_path / "out"
    code, n_duration, n_advance = shortened(original, out)
    for name in ("load_scenario", "simulate("):
        assert name in original, f"the README's Python example does not use {name}"
    assert n_duration >= 1, "the README's Python example has no numeric duration= to shorten for this test"
    namespace = {"__name__": "__readme__"}
    exec(compile(code, str(README) + " (python example)", "exec"), namespace)
    printed = capsys.readouterr().out
    result = namespace.get("result")
    if result is not None:  # the example's simulate() ran for the short duration
        assert result.summary["duration_s"] == pytest.approx(SHORT, abs=1e-9)
        assert result.summary["completed"] is True
    if "result.save(" in original:
        assert (out / "summary.json").is_file() and (out / "trajectory.npz").is_file(), sorted(tmp_path.rglob("*"))
    if n_advance:  # the example drove the diagram with a simulator to the short time
        simulators = [v for v in namespace.values() if hasattr(v, "AdvanceTo") and hasattr(v, "get_context")]
        assert simulators and all(s.get_context().get_time() == pytest.approx(SHORT) for s in simulators)
    assert "Traceback" not in printed
