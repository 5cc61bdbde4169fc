"""``docs/INTERFACES.md``, generated from the code: the diagram's systems, ports and wiring, and
every module's public names with their signatures and the first line of their docstrings.

Nothing in that page is written by hand, so it cannot drift from the code: the systems and
their connections are read from built diagrams (``Diagram.connection_map``), the names from
each module's ``__all__`` and the signatures from :mod:`inspect`. Regenerate it with
``python -m drake_etnmpc.analysis.interfaces docs/INTERFACES.md``; a test fails when it is
out of date.
"""
from __future__ import annotations

import dataclasses
import importlib
import inspect
import pkgutil
import re
import sys
from pathlib import Path

from pydrake.systems.framework import PortDataType

__all__ = ["interfaces_markdown", "write_interfaces"]

#: Every fault section active at once, so that the diagram shows every fault system.
FAULTS = {
    "seed": 0,
    "wind": {"amplitude": 0.5, "t_start": 4.0, "duration": 2.0},
    "mass_change": {"time": 5.0, "mass_factor": 1.3},
    "thrust_loss": {"quad": 0, "fraction": 0.6, "t_start": 5.0},
    "noise": {"position_std": 0.01},
    "comm": {"loss_probability": 0.3},
}
_INDEXED = re.compile(r"^(quad|cable)_(\d+)_(.+)$")


_ROLE = re.compile(r":(?:func|class|meth|mod|attr|data):`~?(?:[\w.]*\.)?([^`]+)`")
_ANNOTATION = re.compile(r"(: |-> )'([^']*)'")


def _summary(obj) -> str:
    """The first paragraph of ``obj``'s own docstring, in Markdown ('' without one)."""
    doc = inspect.getdoc(obj) if getattr(obj, "__doc__", None) else None
    if not doc or (inspect.isclass(obj) and doc.startswith(obj.__name__ + "(")):  # a dataclass's generated one
        return ""
    first = " ".join(line.strip() for line in doc.strip().split("\n\n")[0].splitlines())
    return _ROLE.sub(r"`\1`", first).replace("``", "`")


def _signature(fn) -> str:
    fn = getattr(fn, "py_func", fn)  # a numba dispatcher: its Python source's signature
    try:
        text = str(inspect.signature(fn))
    except (TypeError, ValueError):
        return "(...)"
    return _ANNOTATION.sub(r"\1\2", text).replace('"\'', "").replace('\'"', "")


def _port_names(ports) -> list[str]:
    """Port descriptions with the ports that differ only in a quadrotor index folded into one."""
    out, seen = [], set()
    indices = {}
    for name, text in ports:
        m = _INDEXED.match(name)
        if m:
            indices.setdefault((m.group(1), m.group(3)), []).append(int(m.group(2)))
    for name, text in ports:
        m = _INDEXED.match(name)
        if m:
            key = (m.group(1), m.group(3))
            if key in seen:
                continue
            seen.add(key)
            ids = indices[key]
            name = f"{m.group(1)}_{{i}}_{m.group(3)}" + (f" (i = 0…{max(ids)})" if len(ids) > 1 else "")
            text = text.replace(f"_{ids[0]}_", "_{i}_")
        out.append(f"`{name}` {text}")
    return out


def _port_size(port) -> str:
    return f"({port.size()})" if port.get_data_type() == PortDataType.kVectorValued else "(abstract)"


def _systems_section(diagrams) -> list[str]:
    """One entry per subsystem of the diagrams (quadrotor-indexed ones once), in build order."""
    lines, done = [], set()
    members = {}
    for label, diagram in diagrams:
        for system in diagram.GetSystems():
            labels = members.setdefault(_INDEXED.sub(r"\1_{i}_\3", system.get_name()), [])
            if label not in labels:
                labels.append(label)
    for label, diagram in diagrams:
        sources, targets = {}, {}
        for (sys_in, i_in), (sys_out, i_out) in diagram.connection_map().items():
            sources[(sys_in.get_name(), int(i_in))] = (sys_out.get_name(), sys_out.get_output_port(int(i_out)).get_name())
            targets.setdefault((sys_out.get_name(), int(i_out)), []).append(
                (sys_in.get_name(), sys_in.get_input_port(int(i_in)).get_name()))
        for i in range(diagram.num_input_ports()):
            for sys_in, i_in in diagram.GetInputPortLocators(diagram.get_input_port(i).get_index()):
                sources[(sys_in.get_name(), int(i_in))] = ("diagram input", diagram.get_input_port(i).get_name())
        inserted = bool(done)  # the first diagram's systems are the loop; later ones add to it
        for system in diagram.GetSystems():
            name = system.get_name()
            m = _INDEXED.match(name)
            if name.startswith("log_") or (m and m.group(2) != "0"):
                continue
            shown = f"{m.group(1)}_{{i}}_{m.group(3)}" if m else name
            if shown in done:
                continue
            done.add(shown)
            cls = type(system)
            where = "every diagram" if len(members[shown]) == len(diagrams) else " and ".join(members[shown])
            lines.append(f"- **`{shown}`** (`{cls.__module__}.{cls.__qualname__}`; in {where})")
            ins = []
            for k in range(system.num_input_ports()):
                port = system.get_input_port(k)
                src = sources.get((name, k))
                source = f"← {src[0]} `{src[1]}`" if src else "← unconnected"
                if m:  # quad_0_controller's sources are quad_{i}'s
                    source = source.replace(f"_{m.group(2)}_", "_{i}_")
                ins.append((port.get_name(), f"{_port_size(port)} {source}"))
            outs = []
            for k in range(system.num_output_ports()):
                text = _port_size(system.get_output_port(k))
                if inserted:  # a system only some diagrams have: say where its outputs go
                    feeds = [f"{t[0]} `{t[1]}`" for t in targets.get((name, k), []) if not t[0].startswith("log_")]
                    text += (" → " + ", ".join(feeds)) if feeds else ""
                    if m:
                        text = text.replace(f"_{m.group(2)}_", "_{i}_")
                outs.append((system.get_output_port(k).get_name(), text))
            if ins:
                lines.append("  - inputs: " + "; ".join(_port_names(ins)))
            if outs:
                lines.append("  - outputs: " + "; ".join(_port_names(outs)))
    return lines


def _diagrams():
    from drake_etnmpc.config.loading import load_scenario, scenario_from_dict
    from drake_etnmpc.diagram import build_diagram

    base = load_scenario("paper-circle")
    faults = scenario_from_dict({**FAULTS, "name": "all-faults"})
    return [("`etnmpc`", build_diagram(base, "etnmpc")), ("`geometric`", build_diagram(base, "geometric")),
            ("the diagram with every fault section active", build_diagram(faults, "etnmpc"))]


def _members(cls) -> list[str]:
    out = []
    for name, value in vars(cls).items():
        if name.startswith("_") or name.startswith(("Calc", "Do")):
            continue
        if isinstance(value, property):
            out.append(f"  - `.{name}` (property) {_summary(value)}".rstrip())
        elif isinstance(value, (staticmethod, classmethod)):
            fn = value.__func__
            out.append(f"  - `.{name}{_signature(fn)}` {_summary(fn)}".rstrip())
        elif inspect.isfunction(value):
            sig = _signature(value).replace("(self, ", "(").replace("(self)", "()")
            out.append(f"  - `.{name}{sig}` {_summary(value)}".rstrip())
    return out


def _entry(module, name: str) -> list[str]:
    obj = getattr(module, name)
    if inspect.isclass(obj):
        if dataclasses.is_dataclass(obj):  # the fields' names; their types and defaults are in the source
            sig = "(" + ", ".join(f.name for f in dataclasses.fields(obj) if f.init) + ")"
        else:
            sig = _signature(obj) if "__init__" in vars(obj) else ""
        return [f"- `{name}{sig}` {_summary(obj)}".rstrip()] + _members(obj)
    if callable(obj):
        return [f"- `{name}{_signature(obj)}` {_summary(obj)}".rstrip()]
    if isinstance(obj, (int, float, str, tuple, slice)) and len(repr(obj)) < 80:
        return [f"- `{name} = {obj!r}`"]
    return [f"- `{name}`: {type(obj).__name__}"]


def _modules():
    import drake_etnmpc

    names = ["drake_etnmpc"] + sorted(m.name for m in pkgutil.walk_packages(drake_etnmpc.__path__, "drake_etnmpc.")
                                      if not m.name.endswith("__main__"))
    return [importlib.import_module(n) for n in names]


def _api_section() -> list[str]:
    lines = []
    for module in _modules():
        public = list(getattr(module, "__all__", None) or
                      [n for n, v in vars(module).items() if not n.startswith("_") and
                       (inspect.isclass(v) or inspect.isfunction(v)) and v.__module__ == module.__name__])
        own = [n for n in public if getattr(getattr(module, n), "__module__", module.__name__) == module.__name__
               or not (inspect.isclass(getattr(module, n)) or callable(getattr(module, n)))]
        if hasattr(module, "__path__"):
            own = []  # a package's names live in its modules: listed as re-exports
        again = [n for n in public if n not in own]
        lines += ["", f"### `{module.__name__}`", "", _summary(module)]
        if own:
            lines.append("")
            for name in own:
                lines += _entry(module, name)
        if again:
            lines += ["", "Re-exports: " + ", ".join(f"`{n}`" for n in again) + "."]
    return lines


def interfaces_markdown() -> str:
    """The text of ``docs/INTERFACES.md``."""
    lines = [
        "# Interfaces (generated)",
        "",
        "Generated from the code by `python -m drake_etnmpc.analysis.interfaces docs/INTERFACES.md`;",
        "do not edit by hand (a test fails when it is out of date). What the pieces are for and why:",
        "[DESIGN.md](DESIGN.md); the scenario keys: [scenario-keys.md](scenario-keys.md).",
        "",
        "## The diagram's systems, their ports and what feeds them",
        "",
        "From `build_diagram` on `paper-circle` (N = 4, so λ has 3N − 6 = 6 entries) for the",
        "`etnmpc` and `geometric` controllers (`periodic-nmpc` has the systems of `etnmpc`), and",
        "with every fault section active for the fault systems. Port sizes in parentheses; `←` names",
        "the system and output port an input is connected to, and `→` where the outputs of a system",
        "that only some diagrams have go. The loggers `log_*` are left out.",
        "",
    ]
    diagrams = _diagrams()
    lines += _systems_section(diagrams)
    d = diagrams[0][1]
    lines += ["", "The diagram exports the input "
              + ", ".join(f"`{d.get_input_port(i).get_name()}`" for i in range(d.num_input_ports()))
              + " and the outputs "
              + ", ".join(f"`{d.get_output_port(i).get_name()}`" for i in range(d.num_output_ports())) + "."]
    lines += ["", "## Public names by module", "",
              "Each module's `__all__`: signature and the first line of the docstring (the docstring",
              "itself has the rest)."]
    lines += _api_section()
    return "\n".join(lines) + "\n"


def write_interfaces(path) -> Path:
    """Write :func:`interfaces_markdown` to ``path``."""
    path = Path(path)
    path.write_text(interfaces_markdown(), encoding="utf-8")
    return path


if __name__ == "__main__":
    print(write_interfaces(sys.argv[1] if len(sys.argv) > 1 else "docs/INTERFACES.md"))
