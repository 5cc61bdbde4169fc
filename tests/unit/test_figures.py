"""The figures read back from their matplotlib objects: axes labels and units, log-scale errors,
one labelled line per quadrotor / cable / pair, labelled bounds, a marker for a still payload,
the reference on top, and lines that coincide marked as such (analysis/style.py, plots.py,
compare_figures.py). The runs are synthetic (the team carried rigidly along the reference with a
chosen error), so every expected count and label is known exactly."""
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from drake_etnmpc import load_scenario  # noqa: E402
from drake_etnmpc.analysis import compare_figures as cf  # noqa: E402
from drake_etnmpc.analysis import plots  # noqa: E402
from drake_etnmpc.analysis.results import SimulationResult  # noqa: E402
from drake_etnmpc.analysis.style import mark_coincident  # noqa: E402
from drake_etnmpc.control.reference import make_reference  # noqa: E402
from drake_etnmpc.diagram import initial_state  # noqa: E402

T_END = 4.0


def synthetic(scenario="paper-circle", *, run="etnmpc-medium", error_m=0.05, decay_s=1.0, solves=10,
              controller="etnmpc"):
    """The team translated rigidly along the reference, the payload off it by ``error_m`` in z
    decaying over ``decay_s``; tensions and thrusts at their hover values, cable i's tension
    scaled by (1 + 0.1 i) so that no two coincide."""
    sc = load_scenario(scenario)
    n = sc.n_quads
    t = np.linspace(0.0, T_END, 257)
    ref = make_reference(sc.reference).evaluate_many(t).state()
    x = ref.copy()
    x[:, 2] += error_m * np.exp(-t / decay_s) * (t > 0)
    x0 = initial_state(sc).reshape(1 + n, 13)
    quads = np.repeat(x0[None, 1:], t.size, axis=0)
    quads[:, :, :3] += x[:, None, :3] - x0[0, :3]
    weight = sc.system.payload_mass * 9.81 / n
    tension = weight * (1.0 + 0.1 * np.arange(n))[None, :] * np.ones((t.size, 1))
    command = np.zeros((t.size, n, 4))
    command[..., 0] = sc.system.quad_mass * 9.81 + tension
    tr = dict(t=t, payload_state=x, payload_reference=ref, quad_state=quads, cable_tension=tension,
              quad_command=command)
    if solves:
        tr.update(solve_t=np.linspace(0.0, T_END, solves, endpoint=False), horizon=np.arange(20, 20 - solves, -1))
    summary = dict(scenario=sc.name, controller=controller, run=run, nmpc_solves=solves)
    return SimulationResult(sc, summary, tr)


def compare_results(*, tight_like_periodic=True):
    """Five runs as compare names them; the tight run identical to the periodic one when asked."""
    periodic = synthetic(run="periodic-nmpc", error_m=0.02, decay_s=0.5, solves=40, controller="periodic-nmpc")
    loose = synthetic(run="etnmpc-loose", error_m=0.06, decay_s=1.5, solves=8)
    medium = synthetic(run="etnmpc-medium", error_m=0.04, decay_s=1.0, solves=12)
    if tight_like_periodic:
        tight = synthetic(run="etnmpc-tight", error_m=0.02, decay_s=0.5, solves=40)
    else:
        tight = synthetic(run="etnmpc-tight", error_m=0.03, decay_s=0.7, solves=24)
    geometric = synthetic(run="geometric", error_m=0.08, decay_s=2.0, solves=0, controller="geometric")
    return [periodic, loose, medium, tight, geometric]


def labels(ax):
    return [t.get_text() for t in ax.get_legend().get_texts()]


def lines_labelled(ax, prefix):
    return [line for line in ax.get_lines() if line.get_label().startswith(prefix)]


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


# --------------------------------------------------------------------------- one run's figures


def test_position_error_is_log_scale_in_mm_with_the_solves():
    fig = plots.position_error_figure(synthetic(error_m=0.1))
    (ax,) = fig.axes
    assert ax.get_yscale() == "log"
    assert ax.get_xlabel() == "t [s]" and ax.get_ylabel() == "position error [mm]"
    (err,) = lines_labelled(ax, "|p")
    assert np.max(err.get_ydata()) == pytest.approx(100.0, rel=0.02)  # 0.1 m in mm
    assert "NMPC solves (10)" in labels(ax)
    # the view reaches down to the late, small errors (100 e^-4 mm, 55 times below the start's)
    y = err.get_ydata()
    assert ax.get_ylim()[0] < y[y > 0].min() and ax.get_ylim()[1] > y.max()


@pytest.mark.parametrize("make, member, what, unit", [
    (plots.tension_figure, "cable", "tension", "N"),
    (plots.thrust_figure, "quad", "thrust", "N"),
])
def test_one_labelled_line_per_cable_and_quadrotor_and_named_bounds(make, member, what, unit):
    res = synthetic()
    (ax,) = make(res).axes
    n = res.scenario.n_quads
    assert [line.get_label() for line in lines_labelled(ax, member)] == [f"{member} {i}" for i in range(n)]
    assert len({line.get_color() for line in lines_labelled(ax, member)}) == n
    got = labels(ax)
    assert sum(lab.startswith(f"{what} min") for lab in got) == 1 and sum(lab.startswith(f"{what} max") for lab in got) == 1
    assert not any(lab.startswith("t_min") for lab in got)
    assert ax.get_xlabel() == "t [s]" and ax.get_ylabel().endswith(f"[{unit}]")
    lo, hi = ((res.scenario.nmpc.tension_min, res.scenario.nmpc.tension_max) if what == "tension"
              else (res.scenario.system.thrust_min, res.scenario.system.thrust_max))
    bound_y = sorted(line.get_ydata()[0] for line in lines_labelled(ax, what))
    assert bound_y == [lo, hi]


def test_inter_robot_distances_one_line_per_pair_with_the_separation_bounds():
    res = synthetic()
    (ax,) = plots.distance_figure(res).axes
    pairs = [f"{i}-{j}" for i in range(4) for j in range(i + 1, 4)]
    got = [line.get_label().split(" ")[0] for line in ax.get_lines() if line.get_label()[0].isdigit()]
    assert got == pairs  # six pairs for N = 4
    assert any(lab.startswith("separation min") for lab in labels(ax))
    assert any(lab.startswith("separation max") for lab in labels(ax))
    assert ax.get_ylabel() == "inter-robot distance [m]"
    # the rigid square: the four sides coincide, and so do the two diagonals: marked, not hidden
    marked = [lab for lab in labels(ax) if "(identical to" in lab or "(within" in lab]
    assert len(marked) == 4, labels(ax)


def test_hover_path_marks_the_still_payload_and_draws_the_reference_on_top():
    res = synthetic("hover", error_m=0.0, solves=0, controller="geometric")
    fig = plots.path_3d_figure(res)
    (ax,) = fig.axes
    assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()) == ("x [m]", "y [m]", "z [m]")
    got = labels(ax)
    assert "payload (still)" in got and "quadrotors (still)" in got and "reference start" in got
    (still,) = lines_labelled(ax, "payload (still)")
    assert still.get_marker() not in (None, "None", "", " ")
    (ref,) = [line for line in ax.get_lines() if line.get_label() == "reference"]
    (payload,) = [line for line in ax.get_lines() if line.get_label() == "payload"]
    assert ref.get_linestyle() == "--" and ref.get_zorder() > payload.get_zorder()
    assert ax.computed_zorder is False  # matplotlib keeps the given order in 3-D
    # still payload -> the error figure says so on a linear axis instead of an empty log axis
    (eax,) = plots.position_error_figure(res).axes
    assert any("zero error" in t.get_text() for t in eax.texts)


def test_a_moving_payload_has_no_still_marker():
    (ax,) = plots.path_3d_figure(synthetic()).axes
    assert not lines_labelled(ax, "payload (still)")


def _robust(result, push=(0.47, 0.0, 0.0)):
    """``result`` with the robust variant's logs: a constant push, the external estimate rising to
    it, the NMPC's disturbance to 0.77 of it."""
    t = result.trajectory["t"]
    rise = (1.0 - np.exp(-t))[:, None]
    f = np.r_[push, np.zeros(3)][None, :]
    result.trajectory.update(payload_disturbance=f * np.ones((t.size, 1)), external_wrench_estimate=f * rise,
                             disturbance_estimate=0.77 * f * rise)
    return result


def test_save_run_figures_writes_every_figure(tmp_path):
    written = plots.save_run_figures(_robust(synthetic()), tmp_path)
    assert [p.name for p in written] == list(plots.FIGURE_NAMES)
    no_solves = plots.save_run_figures(synthetic(solves=0, controller="geometric"), tmp_path / "g")
    assert {"horizon.png", "disturbance.png"}.isdisjoint(p.name for p in no_solves)


def test_disturbance_figure_draws_applied_external_and_nmpc_per_axis():
    res = _robust(synthetic())
    fig = plots.disturbance_figure(res)
    assert len(fig.axes) == 3
    for k, ax in enumerate(fig.axes):
        lines = {line.get_label(): line for line in ax.get_lines()}
        assert set(lines) == {"applied", "external estimate", "NMPC's disturbance"}
        np.testing.assert_array_equal(lines["external estimate"].get_ydata(),
                                      res.trajectory["external_wrench_estimate"][:, k])
        np.testing.assert_array_equal(lines["NMPC's disturbance"].get_ydata(),
                                      res.trajectory["disturbance_estimate"][:, k])
        np.testing.assert_array_equal(lines["applied"].get_ydata(), res.trajectory["payload_disturbance"][:, k])
    assert plots.disturbance_figure(synthetic()) is None  # not a robust run


# --------------------------------------------------------------------------- coincident lines


def test_mark_coincident_identical_near_and_apart():
    fig, ax = plt.subplots()
    t = np.linspace(0, 1, 50)
    a, = ax.plot(t, np.sin(t), label="a")
    b, = ax.plot(t, np.sin(t), label="b")          # identical
    c, = ax.plot(t, np.sin(t) + 1e-4, label="c")   # within a line's width of a (view span ~1)
    d, = ax.plot(t, np.sin(t) + 0.3, label="d")    # clearly apart
    ax.legend()
    marked = mark_coincident([a, b, c, d], unit="m")
    assert marked == [("b", "a"), ("c", "a")]
    assert b.get_label() == "b (identical to a)" and c.get_label().startswith("c (within 0.0001 m of a")
    assert d.get_label() == "d" and d.get_marker() in ("None", None, "")
    for line in (b, c):  # dashed, with markers, over the line it hides
        assert line.get_linestyle() != "-" and line.get_marker() not in ("None", None, "")
        assert line.get_zorder() > a.get_zorder()


def test_compare_errors_mark_the_tight_trigger_under_the_periodic_nmpc():
    fig = cf.errors_figure(compare_results())
    (ax,) = fig.axes
    assert ax.get_yscale() == "log" and ax.get_ylabel() == "position error [mm]"
    got = labels(ax)
    assert len(ax.get_lines()) == 5
    (tight,) = [lab for lab in got if lab.startswith("etnmpc-tight")]
    assert "(identical to periodic-nmpc)" in tight
    assert not any("identical" in lab for lab in got if not lab.startswith("etnmpc-tight"))
    fig = cf.errors_figure(compare_results(tight_like_periodic=False))
    assert not any("identical" in lab or "within" in lab for lab in labels(fig.axes[0]))


def test_compare_paths_and_horizons_mark_coincident_runs():
    got = labels(cf.paths_figure(compare_results()).axes[0])
    assert any(lab.startswith("etnmpc-tight") and "identical to periodic-nmpc" in lab for lab in got), got
    assert "reference" in got
    hor = cf.horizons_figure(compare_results())
    got = labels(hor.axes[0])
    assert len(got) == 4  # the NMPC runs
    assert any(lab.startswith("etnmpc-tight") and "identical to periodic-nmpc" in lab for lab in got), got


# --------------------------------------------------------------------------- the paper's figures


@pytest.mark.parametrize("make, names, unit", [
    (cf.trigger_position_figure, ("x", "y", "z"), "m"),
    (cf.trigger_velocity_figure, ("vx", "vy", "vz"), "m/s"),
])
def test_paper_figs_5_and_6_components_against_the_reference(make, names, unit):
    fig = make(compare_results(tight_like_periodic=False))
    assert len(fig.axes) == 3
    for ax, name in zip(fig.axes, names):
        assert ax.get_ylabel() == f"{name} [{unit}]"
        runs = [line.get_gid() for line in ax.get_lines() if line.get_gid()]
        assert runs == ["etnmpc-loose", "etnmpc-medium", "etnmpc-tight"]  # the three trigger conditions
        (ref,) = [line for line in ax.get_lines() if line.get_label() == "reference"]
        assert ref.get_linestyle() == "--"
    assert fig.axes[-1].get_xlabel() == "t [s]"
    colours = {line.get_gid(): line.get_color() for line in fig.axes[0].get_lines() if line.get_gid()}
    assert colours == {"etnmpc-loose": "tab:red", "etnmpc-medium": "tab:blue", "etnmpc-tight": "tab:green"}


def test_paper_fig_5_draws_the_payload_position():
    results = compare_results(tight_like_periodic=False)
    ax = cf.trigger_position_figure(results).axes[2]
    (loose,) = [line for line in ax.get_lines() if line.get_gid() == "etnmpc-loose"]
    np.testing.assert_array_equal(loose.get_ydata(), results[1].trajectory["payload_state"][:, 2])


def test_paper_fig_7_six_distances_per_trigger_condition_with_bounds():
    results = compare_results(tight_like_periodic=False)
    fig = cf.trigger_distances_figure(results)
    assert len(fig.axes) == 3
    sc = results[0].scenario
    for ax, run in zip(fig.axes, ("etnmpc-loose", "etnmpc-medium", "etnmpc-tight")):
        assert ax.get_title().startswith(run) and ax.get_ylabel() == "distance [m]"
        pairs = [line for line in ax.get_lines() if line.get_label()[0].isdigit()]
        assert len(pairs) == 6
        bounds = sorted(line.get_ydata()[0] for line in lines_labelled(ax, "separation"))
        assert bounds == [sc.nmpc.separation_min, sc.nmpc.separation_max]
        # the rigid team's distances: 0.61 m adjacent, 0.86 m diagonal (DESIGN.md section 4)
        d = sorted(float(line.get_ydata()[0]) for line in pairs)
        assert d[0] == pytest.approx(0.6096, abs=1e-3) and d[-1] == pytest.approx(0.6096 * np.sqrt(2), abs=1e-3)


def test_paper_fig_4_path_in_3d():
    fig = cf.trigger_path_3d_figure(compare_results(tight_like_periodic=False))
    (ax,) = fig.axes
    assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()) == ("x [m]", "y [m]", "z [m]")
    assert [line.get_gid() for line in ax.get_lines() if line.get_gid()] == [
        "etnmpc-loose", "etnmpc-medium", "etnmpc-tight"]
    assert {"reference", "reference start"} <= set(labels(ax))


def test_no_trigger_runs_no_paper_figures():
    only = [r for r in compare_results() if not r.summary["run"].startswith("etnmpc-")]
    for make in (cf.trigger_path_3d_figure, cf.trigger_position_figure, cf.trigger_velocity_figure,
                 cf.trigger_distances_figure):
        assert make(only) is None


def test_every_compare_figure_has_a_caption_with_the_scenarios_numbers(tmp_path):
    results = compare_results()
    paths = cf.save_compare_figures(results, tmp_path)
    assert [p.name for p in paths] == list(cf.COMPARE_FIGURES)
    captions = cf.figure_captions(results)
    assert set(captions) == set(cf.COMPARE_FIGURES)
    for n in (4, 5, 6, 7):
        assert sum(f"Fig. {n}" in c for c in captions.values()) == 1
    assert "0.35 m" in captions["inter_robot_distances_triggers.png"]
    assert "0.61 m" in captions["inter_robot_distances_triggers.png"]
    assert "0.86 m" in captions["inter_robot_distances_triggers.png"]
