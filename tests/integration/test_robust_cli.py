"""The robust variant's keys and flags: every bad value gets one line naming it and exit status 2."""
from __future__ import annotations

import pytest

from drake_etnmpc.config.loading import scenario_from_dict
from drake_etnmpc.config.params import ScenarioError
from tests.cli_main import assert_one_line_error, run_main


# The command line through ``main`` in this process (tests/cli_main.py).
run = run_main


BAD_KEYS = [
    ('[nmpc]\nrobust = "yes"\n', ["[nmpc] robust", "yes"]),
    ("[trigger]\nkappa = -1.0\n", ["[trigger] kappa", "-1"]),
    ("[trigger]\nsigma_waiver = -1.0\n", ["[trigger] sigma_waiver", "-1"]),
    ("[trigger]\nrobust_q_scale = 0.0\n", ["[trigger] robust_q_scale", "0"]),
    ("[trigger]\nrepeat_plans = 2\n", ["[trigger] repeat_plans", "2"]),
    ("[nmpc]\nrobust = true\n[comm]\ndelay = 0.7\n", ["[comm] delay = 0.7", "input_delay = 0.23", "0.9 s"]),
    ("[nmpc]\nrobust = true\ncable_lag_wn = 9.8\ninput_delay = 0.0\n[comm]\ndelay = 0.2\n",
     ["[nmpc] cable_lag_wn = 9.8", "[comm] delay = 0.2"]),
    ('[noise]\nmeasurement = "lidar"\n', ["[noise] measurement", "lidar", "full, pose"]),
    ("[noise]\nvelocity_cutoff_hz = 0.0\n", ["[noise] velocity_cutoff_hz"]),
    ("[noise]\ntension_std = -0.1\n", ["[noise] tension_std", "-0.1"]),
    ('[noise]\nmeasurement = "pose"\nvelocity_std = 0.01\n', ["[noise] velocity_std", "pose"]),
    ("[estimator]\nacceleration_noise = 0.0\n", ["[estimator] acceleration_noise"]),
    ("[estimator]\nforce_rate_noise = [0.1, 0.1]\n", ["[estimator] force_rate_noise"]),
    ("[estimator]\nmeasurement_std_floor = [0.001, 0.001, -1.0, 0.001]\n", ["[estimator] measurement_std_floor"]),
    ("[estimator]\nno_such_key = 1\n", ["no_such_key"]),
]


@pytest.mark.parametrize("text, words", BAD_KEYS)
def test_bad_value_of_a_new_key_is_refused(text, words):
    import tomllib

    with pytest.raises(ScenarioError) as e:
        scenario_from_dict(tomllib.loads(text))
    for w in words:
        assert w in str(e.value), (w, str(e.value))
    assert "\n" not in str(e.value)


def test_bad_key_on_the_command_line_exits_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\n[noise]\nmeasurement = "lidar"\n')
    rc, out, err = run("simulate", "--scenario", str(bad), "--duration", "0.1", "--out", str(tmp_path / "o"))
    assert_one_line_error(rc, err, "[noise] measurement", "lidar")


def test_robust_flag_on_a_delay_it_cannot_model_exits_2(tmp_path):
    """The check of the [comm] delay runs where --robust turns the variant on, not only on load."""
    slow = tmp_path / "slow.toml"
    slow.write_text('name = "slow"\n[comm]\ndelay = 0.7\n')
    rc, out, err = run("simulate", "--scenario", str(slow), "--robust", "--duration", "0.1", "--out", str(tmp_path / "o"))
    assert_one_line_error(rc, err, "--robust", "[comm] delay = 0.7")


@pytest.mark.parametrize("args, words", [
    (["simulate", "--controller", "geometric", "--robust"], ["--robust", "geometric"]),
    (["compare", "--suite", "realistic", "--robust"], ["--robust", "--suite realistic"]),
    (["compare", "--suite", "realistic", "--scenario", "hover"], ["--scenario", "--suite realistic"]),
    (["compare", "--suite", "unreal"], ["--suite", "unreal"]),
    (["sweep", "--robust", "--param", "seed=0,1", "--workers", "0"], ["--robust", "geometric"]),
])
def test_bad_robust_flags_exit_2(args, words, tmp_path):
    rc, out, err = run(*args, "--out", str(tmp_path / "o"))
    assert_one_line_error(rc, err, *words)
