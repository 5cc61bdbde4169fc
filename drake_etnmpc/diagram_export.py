"""Export the diagram's graph: Drake's own Graphviz DOT, and SVG where ``dot`` is installed.

The files under ``diagrams/`` in the repository are produced by
``drake-etnmpc diagram --controller C --out diagrams`` for each controller on
``paper-circle``; a test regenerates them and fails when they are out of date.
"""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from .diagram import build_diagram
from .scenario import Scenario

__all__ = ["diagram_dot", "export_diagram"]


def diagram_dot(scenario: Scenario, controller: str) -> str:
    """The whole diagram as Graphviz DOT text (``Diagram.GetGraphvizString``)."""
    diagram = build_diagram(scenario, controller)
    return diagram.GetGraphvizString(max_depth=1) + "\n"


def export_diagram(scenario: Scenario, controller: str, out_dir) -> list[Path]:
    """Write ``<controller>.dot`` (and ``<controller>.svg`` when Graphviz is installed)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    dot_path = out / f"{controller}.dot"
    dot_path.write_text(diagram_dot(scenario, controller))
    paths = [dot_path]
    exe = shutil.which("dot")
    if exe:
        svg = out / f"{controller}.svg"
        subprocess.run([exe, "-Tsvg", str(dot_path), "-o", str(svg)], check=True)
        paths.append(svg)
    return paths
