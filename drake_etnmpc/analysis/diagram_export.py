"""Export the diagram's graph: Drake's own Graphviz DOT, and SVG where ``dot`` is installed.

The files under ``diagrams/`` in the repository are produced by
``drake-etnmpc diagram --controller C --out diagrams`` for each controller on
``paper-circle``; a test regenerates them and fails when they are out of date.
"""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

from drake_etnmpc.diagram import build_diagram
from drake_etnmpc.config.scenario import Scenario

__all__ = ["diagram_dot", "export_diagram"]


def diagram_dot(scenario: Scenario, controller: str) -> str:
    """The whole diagram as Graphviz DOT text (``Diagram.GetGraphvizString``)."""
    diagram = build_diagram(scenario, controller)
    return _stable_ids(diagram.GetGraphvizString(max_depth=1)) + "\n"


_ID = re.compile(r"\b(s|_|cluster|clusters)(\d+)(in|out|diagram|subsystems)?\b")


def _stable_ids(dot: str) -> str:
    """Renumber Drake's system ids (process-wide counters) in order of appearance.

    The ids in Graphviz node names depend on how many systems the process built
    before; renumbering (and sorting the edges) makes the text a function of the
    diagram alone.
    """
    ids: dict[str, int] = {}

    def sub(m):
        k = ids.setdefault(m.group(2), len(ids))
        return f"{m.group(1)}{k}{m.group(3) or ''}"

    lines = _ID.sub(sub, dot).splitlines()
    # Drake emits the edges in an order that depends on memory layout: sort them in place.
    edge = [i for i, line in enumerate(lines) if " -> " in line]
    for i, line in zip(edge, sorted(lines[i] for i in edge)):
        lines[i] = line
    return "\n".join(lines)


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
