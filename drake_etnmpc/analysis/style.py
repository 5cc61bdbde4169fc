"""One look for every figure: colours and line styles per run and per quadrotor, bound lines,
log-scale error axes, and the marking of lines that coincide.

The trigger conditions keep the paper's colours (its Figs. 4-7): red for the loose condition
(fewest solves), blue for the medium one, green for the tight one. Lines that lie on top of
each other (the periodic NMPC under a trigger that fires every step, a still payload's
reference) are restyled by :func:`mark_coincident` so that both stay visible, and their legend
entry says so.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["RUN_STYLES", "REFERENCE_STYLE", "BOUND_STYLE", "LEGEND_OUTSIDE", "run_style", "quad_color", "pair_label",
           "draw_bounds", "log_error_axis", "mark_coincident", "mark_still", "save_figure", "STILL_M", "RESOLUTION"]

#: Colour, width and line style of each run of ``compare`` (and of ``simulate``'s controller
#: names). The periodic NMPC, the baseline, is a wide pale band under the others, so a run that
#: follows it for a while (the tight trigger fires every step at first) shows it through.
RUN_STYLES = {
    "periodic-nmpc": dict(color="black", ls="-", lw=3.0, alpha=0.35, zorder=2),
    "etnmpc-loose": dict(color="tab:red", ls="-", lw=1.1, zorder=3),
    "etnmpc-medium": dict(color="tab:blue", ls="-", lw=1.1, zorder=3),
    "etnmpc-tight": dict(color="tab:green", ls="-", lw=1.1, zorder=3),
    "geometric": dict(color="tab:purple", ls="-.", lw=1.1, zorder=3),
    "etnmpc": dict(color="tab:blue", ls="-", lw=1.1, zorder=3),
}
#: The reference: dashed, drawn over the runs so that it stays visible where they follow it.
REFERENCE_STYLE = dict(color="0.25", ls="--", lw=1.2, zorder=5)
#: Legend right of its panel, for panels with many lines.
LEGEND_OUTSIDE = dict(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
#: Constraint bounds (tension, thrust, separation).
BOUND_STYLE = dict(color="0.3", lw=1.0)
#: Lines closer than this share of the plotted range are one line to the eye (a line's width).
RESOLUTION = 1e-3
#: A path shorter than this (m) is a still point and gets a marker.
STILL_M = 1e-3
#: Dashes and markers that :func:`mark_coincident` gives the second, third, ... of coinciding lines.
_COINCIDENT_DASHES = ((0, (5, 3)), (0, (2, 2)), (0, (1, 3)))
_COINCIDENT_MARKERS = ("o", "s", "^", "D", "v")


def run_style(label: str) -> dict:
    """Matplotlib keyword arguments (colour, width, line style, z-order) of a run's line."""
    return dict(RUN_STYLES.get(label, dict(color="tab:gray", ls="-", lw=1.1, zorder=3)))


def quad_color(i: int) -> str:
    """The colour of quadrotor (or cable, or pair) ``i``: matplotlib's tab10 cycle."""
    return f"C{i % 10}"


def pair_label(i: int, j: int) -> str:
    """The legend label of the distance between quadrotors ``i`` and ``j``: ``"0-1"``."""
    return f"{i}-{j}"


def draw_bounds(ax, lower: float, upper: float, what: str, unit: str) -> None:
    """Horizontal lines at a constraint's bounds, labelled ``"<what> min (<value> <unit>)"`` and
    ``"<what> max (...)"``: dotted for the minimum, dash-dotted for the maximum."""
    ax.axhline(lower, ls=":", label=f"{what} min ({lower:g} {unit})", **BOUND_STYLE)
    ax.axhline(upper, ls="-.", label=f"{what} max ({upper:g} {unit})", **BOUND_STYLE)


def log_error_axis(ax, values, *, decades: float = 4.0) -> None:
    """A log-scale y axis for errors: zeros (a run that starts on its reference) are not drawn,
    and the axis spans at most ``decades`` below the largest error. Errors that are all zero
    (an exact equilibrium) keep a linear axis that says so."""
    v = np.asarray(values, dtype=float).ravel()
    v = v[np.isfinite(v) & (v > 0)]
    if not v.size:  # nothing to put on a log axis: say so on a linear one
        ax.set_ylim(-0.05, 1.0)
        ax.text(0.5, 0.5, "zero error throughout", transform=ax.transAxes, ha="center", va="center")
        ax.grid(alpha=0.3)
        return
    ax.set_yscale("log")
    top = float(v.max())
    ax.set_ylim(max(float(v.min()), top * 10.0 ** -decades) * 0.8, top * 1.5)
    ax.grid(alpha=0.3, which="both")


def _points(line) -> np.ndarray:
    """A line's vertices as an (n, 2) or (n, 3) array (3-D lines included)."""
    if hasattr(line, "get_data_3d"):
        return np.column_stack([np.asarray(a, dtype=float) for a in line.get_data_3d()])
    x, y = line.get_data()
    return np.column_stack([np.asarray(x, dtype=float), np.asarray(y, dtype=float)])


def _view_spans(ax) -> np.ndarray:
    """The spans of the axes' view limits, per coordinate (x, y and, in 3-D, z), in data units."""
    limits = [ax.get_xlim(), ax.get_ylim()] + ([ax.get_zlim()] if hasattr(ax, "get_zlim") else [])
    return np.array([abs(hi - lo) for lo, hi in limits], dtype=float)


def mark_coincident(lines, *, tol=None, rtol: float = 0.0, unit: str = "") -> list[tuple[str, str]]:
    """Restyle every line that coincides with an earlier one in ``lines``.

    Two lines coincide when they have the same number of vertices and every coordinate of every
    vertex is within ``tol + rtol * |value|`` of the other line's (``rtol`` for log axes, where
    what is seen is the ratio). ``tol`` (a number, or one per coordinate) defaults to
    :data:`RESOLUTION` of the span of each coordinate's view limits (about a line's width
    there), so call it once the axes hold everything that sets their limits. The later line gets a dash, hollow
    markers and a higher z-order, so that the earlier line shows through, and its legend label
    gets ``"(identical to <earlier>)"`` (no difference at all) or ``"(within <d> <unit> of
    <earlier>)"``.

    Returns:
        The ``(later, earlier)`` label pairs that were marked.
    """
    lines = list(lines)
    marked: list[tuple[str, str]] = []
    if lines and tol is None:
        tol = RESOLUTION * _view_spans(lines[0].axes)
    done: set[int] = set()
    for j, b in enumerate(lines):
        pb = _points(b)
        for a in lines[:j]:
            if id(a) in done:
                continue
            pa = _points(a)
            if pa.shape != pb.shape or pa.size == 0:
                continue
            with np.errstate(invalid="ignore"):
                gap = np.abs(pa - pb)
                d = float(np.nanmax(gap))
                if not np.all((gap <= tol + rtol * np.abs(pa)) | (np.isnan(pa) & np.isnan(pb))):
                    continue
            k = len(marked)
            label_a, label_b = a.get_gid() or a.get_label(), b.get_label()
            b.set_linestyle(_COINCIDENT_DASHES[k % len(_COINCIDENT_DASHES)])
            b.set_marker(_COINCIDENT_MARKERS[k % len(_COINCIDENT_MARKERS)])
            b.set_markerfacecolor("none")
            b.set_markersize(5)
            b.set_markevery(max(1, pb.shape[0] // 12))
            b.set_zorder(max(a.get_zorder(), b.get_zorder()) + 1)
            note = f"identical to {label_a}" if d == 0.0 else f"within {d:.1g} {unit} of {label_a}".replace("  ", " ")
            b.set_label(f"{label_b} ({note})")
            marked.append((label_b, label_a))
            done.add(id(b))
            break
    return marked


def mark_still(ax, points, *, label: str, color, marker: str = "o", zorder: float = 6) -> bool:
    """A marker at a path that does not move (extent below :data:`STILL_M`); returns whether it
    was still. ``points`` is (T, 2) or (T, 3) (then ``ax`` is a 3-D axes)."""
    p = np.asarray(points, dtype=float)
    if p.size == 0 or float(np.max(np.ptp(p, axis=0))) >= STILL_M:
        return False
    ax.plot(*p[:1].T, marker=marker, ms=8, ls="none", color=color, markerfacecolor="none", mew=1.8,
            label=label, zorder=zorder)
    return True


def save_figure(fig, path) -> Path:
    """Lay out, write (PNG, 110 dpi) and close ``fig``; returns ``path``."""
    path = Path(path)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
