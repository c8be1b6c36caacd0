"""The `design` command: JSON keys, gains file, figures, exit status 2 with one line on bad input."""

import io
import json
import os
import subprocess
import sys
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pytest

from altitude_lqg.analysis.robustness import analyse
from altitude_lqg.cli import design as design_cli
from altitude_lqg.core.cli_common import exit_code
from altitude_lqg.evaluation import gusts as fused_gusts
from altitude_lqg.plant.model import load_plant
from altitude_lqg.synthesis.gains_io import load_gains_file

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results.json"

# measured: the (19) ceiling at DC of any integrating design on Table 1 (T(0) = 1), which the search reaches
DC_CAP_19_DB = 1.34
SEARCH_BELOW_CAP_DB = 0.02  # the search's worst margin is within this of the ceiling

GOOD_PLANT = """plant:
  g: 9.81
  nominal: {m: 1.7, tau: 0.0487, zeta: 0.4286, tmax: 43.5417}
  min:     {m: 1.65, tau: 0.01, zeta: 0.2395, tmax: 41.9049}
  max:     {m: 2.45, tau: 0.1192, zeta: 0.6176, tmax: 45.1786}
"""


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    """One in-process run with the paper's weights, JSON output, no figures (and its text report)."""
    out = tmp_path_factory.mktemp("design")
    buf = io.StringIO()
    with redirect_stdout(buf):
        code = design_cli.main(["--json", "--no-figures", "--out", str(out)])
    return code, buf.getvalue(), out


def _check_keys(rep: dict) -> None:
    assert len(rep["K"]) == 4 and len(rep["Kf"]) == 3 and len(rep["Kd"]) == 4 and len(rep["L"]) == 3
    assert np.asarray(rep["phi"]).shape == (3, 3) and len(rep["gamma"]) == 3
    assert rep["rate_hz"] == 1000.0 and 0 < rep["u_trim"] < 1
    assert set(rep["bounds"]) == {"14a", "14b", "15", "19"}
    for entry in rep["bounds"].values():
        for kind in ("continuous", "sampled"):
            assert isinstance(entry[kind]["passed"], bool)
            assert isinstance(entry[kind]["margin_db"], float)
            assert entry[kind]["passed"] == (entry[kind]["margin_db"] > 0)
    for kind in ("continuous", "sampled"):
        m = rep["margins"][kind]
        assert {"gain_margin_upper_db", "phase_margin_deg", "disk_margin"} <= set(m)
    td = rep["time_domain"]
    for key in ("nominal_step", "corners_step", "noisy_step"):
        assert {"overshoot_pct", "settling_s", "steady_error_m"} <= set(td[key])


def test_json_report_has_the_public_keys(paper_run):
    code, stdout, out = paper_run
    assert code == 0
    lines = [ln for ln in stdout.splitlines() if ln.strip()]
    assert len(lines) == 1  # exactly one JSON object
    rep = json.loads(lines[0])
    _check_keys(rep)
    np.testing.assert_allclose(rep["K"], [12.29, 3.576, 0.04937, -7.071], rtol=1e-3)
    assert set(rep["multirate"]) == {"pressure", "gps", "slam", "px4"}
    assert rep["files"]["gains"] == str(out / "gains.yaml")


def test_without_a_command_rate_there_is_no_hold_in_the_report(paper_run):
    rep = json.loads(paper_run[1])
    assert rep["command_rate_hz"] is None
    assert not any("at_command_rate" in mr or "command_rate_hz" in mr for mr in rep["multirate"].values())


@pytest.fixture(scope="module")
def held_run(tmp_path_factory):
    """The paper's weights with the commands held at 100 Hz (the PX4 bridge's default rate_hz)."""
    out = tmp_path_factory.mktemp("design_held")
    buf = io.StringIO()
    with redirect_stdout(buf):
        code = design_cli.main(["--json", "--no-figures", "--command-rate-hz", "100", "--out", str(out)])
    assert code == 0
    return json.loads(buf.getvalue()), out


def test_command_rate_figures_stand_next_to_the_ones_without_a_hold(held_run, paper_run):
    rep, _ = held_run
    plain = json.loads(paper_run[1])
    assert rep["command_rate_hz"] == 100.0
    keys = {"source", "command_rate_hz", "offsets", "gain_margin_upper_db", "gain_margin_lower_db"}
    keys |= {"phase_margin_deg", "best_phase_margin_deg", "worst_offset_ticks", "corners_stable"}
    keys |= {"worst_corner_radius", "phase_margin_cost_deg"}
    held = {}
    for name, mr in rep["multirate"].items():
        held[name] = h = mr["at_command_rate"]
        assert {k: v for k, v in mr.items() if k != "at_command_rate"} == plain["multirate"][name]  # unchanged
        assert set(h) == keys
        assert h["command_rate_hz"] == 100.0 and h["offsets"] >= 1
        if h["phase_margin_deg"] is None:  # -inf: unstable at some phase (JSON null)
            assert not h["corners_stable"] and h["phase_margin_cost_deg"] is None
        else:
            assert h["phase_margin_cost_deg"] == pytest.approx(mr["phase_margin_deg"] - h["phase_margin_deg"])
    # measured (docs/px4.md): the barometer loses 9.98 deg, SLAM 5.03 deg; with GPS unstable at some phase
    assert held["pressure"]["phase_margin_cost_deg"] == pytest.approx(9.98, abs=0.01)
    assert held["slam"]["phase_margin_cost_deg"] == pytest.approx(5.03, abs=0.01)
    assert held["gps"]["phase_margin_deg"] is None and held["gps"]["best_phase_margin_deg"] > 90.0
    fused = rep["flown_fused_at_command_rate"]
    assert [f["name"] for f in fused] == [f["name"] for f in rep["flown_fused"]]
    for f, f0 in zip(fused, rep["flown_fused"], strict=True):
        assert set(f) == {"name", "command_rate_hz", "stable", "phase_margin_deg"} | {
            "gain_margin_upper_db",
            "gain_margin_lower_db",
            "phase_margin_deg_without_hold",
        }
        # the held loop is lifted without the sources' latency: its cost against the same loop unheld
        # (measured 0.09-1.24 deg); the latency's own (flown_fused) is up to 6.2 deg (GPS alone)
        assert 0.0 < f["phase_margin_deg_without_hold"] - f["phase_margin_deg"] < 2.0
        assert f0["phase_margin_deg"] <= f["phase_margin_deg_without_hold"] + 1e-9
    assert "flown_fused_at_command_rate" not in json.loads(paper_run[1])


def test_text_report_says_what_the_hold_costs(held_run):
    rep, out = held_run
    robust = analyse(load_gains_file(out / "gains.yaml"), load_plant())
    text = design_cli.text_report(rep, robust)
    held_lines = [ln for ln in text.splitlines() if ln.startswith("    at 100 Hz commands")]
    assert len(held_lines) == len(rep["multirate"])
    assert any("costs 9.98 deg of phase margin vs 1000 Hz" in ln for ln in held_lines)
    assert any("UNSTABLE at some phase" in ln for ln in held_lines)  # GPS


def test_gains_file_loads_back_with_the_reported_gains(paper_run):
    _, stdout, out = paper_run
    rep = json.loads(stdout)
    g = load_gains_file(out / "gains.yaml")
    np.testing.assert_allclose(g.kd, rep["Kd"], rtol=1e-12)
    np.testing.assert_allclose(g.phi, rep["phi"], rtol=1e-12)
    np.testing.assert_allclose(g.observer_every_tick.l, rep["L"], rtol=1e-9)
    assert g.ref_time_constant_s == rep["ref_time_constant_s"] == 0.0


def test_text_report_names_every_bound(paper_run):
    _, stdout, out = paper_run
    rep = json.loads(stdout)
    robust = analyse(load_gains_file(out / "gains.yaml"), load_plant())
    text = design_cli.text_report(rep, robust)
    for label in ("(14a)", "(14b)", "(15)", "(19)", "overshoot", "pressure", "gps", "slam"):
        assert label in text
    # the paper's design meets (14a) and (14b), fails (15) and (19): the text says which
    rows = {ln.split()[0]: ln for ln in text.splitlines() if ln.startswith("  (1")}
    assert [rows[b].count("met ") for b in ("(14a)", "(14b)", "(15)", "(19)")] == [2, 2, 0, 0]
    assert [rows[b].count("FAILS") for b in ("(14a)", "(14b)", "(15)", "(19)")] == [0, 0, 2, 2]


def test_figures_are_written(paper_run, tmp_path):
    from altitude_lqg.evaluation.design_figures import write_figures

    g = load_gains_file(paper_run[2] / "gains.yaml")
    paths = write_figures(g, load_plant(), tmp_path)
    names = {"fig5_lqr_loop.png", "fig6_sensitivity.png", "fig7_complementary.png", "fig9_step.png"}
    assert {p.name for p in paths} == names
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10000, p


def _write(tmp_path, text: str):
    f = tmp_path / "plant.yaml"
    f.write_text(text)
    return str(f)


@pytest.mark.parametrize(
    "argv_maker",
    [
        lambda t: ["--plant", str(t / "missing.yaml")],
        lambda t: ["--plant", _write(t, "plant: [unclosed")],
        lambda t: ["--plant", _write(t, "plant:\n  nominal: {m: 1.7, tau: 0.05, zeta: 0.4}\n")],
        lambda t: ["--plant", _write(t, GOOD_PLANT.replace("m: 1.7,", "m: -1.7,"))],
        lambda t: ["--plant", _write(t, GOOD_PLANT.replace("tau: 0.1192", "tau: 0.001"))],  # min > max
        lambda t: ["--plant", _write(t, GOOD_PLANT.replace("zeta: 0.4286", "zeta: abc"))],
        lambda t: ["--r", "0"],
        lambda t: ["--mu", "-1"],
        lambda t: ["--q-i", "nan"],
        lambda t: ["--rate", "0"],
        lambda t: ["--rate", "fast"],
        lambda t: ["--rate", "1e6"],
        lambda t: ["--r", "1e-300"],  # no stabilising Riccati solution
        lambda t: ["--q-v", "1e30"],
        lambda t: ["--no-such-flag"],
        lambda t: ["--search", "--search-points", "1"],
        lambda t: ["--out", _write(t, "a file, not a directory")],
        lambda t: ["--command-rate-hz", "0"],
        lambda t: ["--command-rate-hz", "-100"],
        lambda t: ["--command-rate-hz", "nan"],
        lambda t: ["--command-rate-hz", "fast"],
        lambda t: ["--command-rate-hz", "1500"],  # above the controller's 1 kHz
        lambda t: ["--rate", "500", "--command-rate-hz", "600"],
        lambda t: ["--command-rate-hz", "0.001"],  # a lifted period of 10^6 ticks
        lambda t: ["--fused", "--gust-sets", "bogus"],
        lambda t: ["--fused", "--gust-sets", ","],
    ],
)
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, argv_maker):
    argv = argv_maker(tmp_path)
    code = exit_code(
        design_cli.main,
        [*argv, "--no-figures"] if "--out" in argv else [*argv, "--no-figures", "--out", str(tmp_path / "o")],
    )
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err


def test_fused_design_reports_the_gust_peak_and_the_calm_noise_per_source_set(tmp_path):
    """`design --fused` flies the 4 m/s, 2 s gust and a calm hover per source set (here SLAM alone, one seed)
    next to the margins: the figures agree with the README's gust table for that set (a mean over 5 seeds of
    the whole grid, other noise streams: within 10 %; the calm hover is the same flight as the table's), and the
    cascade's peak stands beside them."""
    buf = io.StringIO()
    with redirect_stdout(buf):
        code = design_cli.main(["--fused", "--json", "--no-figures", "--gust-sets", "slam", "--out", str(tmp_path)])
    assert code == 0
    got = json.loads(buf.getvalue())["fused_trade_off"]
    assert list(got) == ["slam"]
    t = got["slam"]
    sets = json.loads(RESULTS.read_text())["fused-gusts"]["sets"]
    row = next(r for r in sets["slam"]["gusts"] if (r["amplitude_mps"], r["duration_s"]) == (4.0, 2.0))
    assert t["peak_m"] == pytest.approx(row["peak_m"], rel=0.10)
    assert t["corners_peak_max_m"] == pytest.approx(row["corners_peak_max_m"], rel=0.10)
    calm = sets["slam"]["calm_command_std"]
    assert [t["calm_command_std"], t["calm_command_std_worst_corner"]] == pytest.approx(calm, rel=1e-4)
    assert set(t["baseline_peak_m"]) == {"pressure", "slam"} and min(t["baseline_peak_m"].values()) > 0.05
    # the front's other end (--trade-off): the adaptation off is the calm setting always, no louder in calm
    # air and pushed further by the gust (every source fused: 0.0110 against 0.0116, 2.2x the peak; docs/nodes.md)
    gains = load_gains_file(tmp_path / "gains.yaml")
    (off,) = fused_gusts.trade_off_front(load_plant(), gains, ("slam",), (None,))
    assert off["threshold"] is None and not off["default"]
    assert off["calm_command_std_worst_corner"] <= t["calm_command_std_worst_corner"] * 1.01
    assert off["peak_m"] > t["peak_m"] * 1.05


def _command() -> list[str]:
    exe = os.path.join(os.path.dirname(sys.executable), "altitude-lqg")
    return [exe] if os.path.exists(exe) else [sys.executable, "-m", "altitude_lqg.cli"]


def test_search_finds_a_design_meeting_every_bound(tmp_path):
    """Coarse grid (2 points per weight) and the Nelder-Mead refinement; the gains file is the found design.

    A subprocess, so that single-threaded BLAS applies (set before numpy loads; in-process, pytest has
    loaded numpy already and OpenBLAS threads make the thousands of tiny Riccati solves far slower).
    """
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    argv = ["design", "--search", "--search-points", "2", "--json", "--no-figures", "--out", str(tmp_path)]
    proc = subprocess.run([*_command(), *argv], capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr
    rep = json.loads(proc.stdout)
    _check_keys(rep)
    s = rep["search"]
    met = all(rep["bounds"][b]["sampled"]["passed"] for b in ("14a", "14b", "15", "19"))
    assert s["all_met"] == met == (s["worst_margin_db"] > 0)
    assert s["worst_margin_db"] == pytest.approx(rep["worst_margin_db"]["sampled"], abs=0.2)  # 200 vs 600 points
    # every bound met, up to the cap that the plant uncertainty puts on (19) at DC for any integrating loop
    assert s["all_met"] and all(v > 0 for v in s["margins_db"].values())
    assert s["dc_cap_19_db"] == pytest.approx(DC_CAP_19_DB, abs=0.005)
    assert s["dc_cap_19_db"] - SEARCH_BELOW_CAP_DB <= s["worst_margin_db"] <= s["dc_cap_19_db"] + 1e-6
    g = load_gains_file(tmp_path / "gains.yaml")
    np.testing.assert_allclose(g.kd, rep["Kd"], rtol=1e-12)
    assert g.weights.mu == pytest.approx(s["weights"]["mu"])
    assert g.ref_time_constant_s == rep["ref_time_constant_s"]
    assert rep["ref_time_constant_s"] in [row["ref_time_constant_s"] for row in s["prefilter_candidates"]]


def test_command_line_subprocess(tmp_path):
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    cmd = _command()
    proc = subprocess.run(
        [*cmd, "design", "--json", "--no-figures", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    rep = json.loads(proc.stdout)
    _check_keys(rep)
    assert (tmp_path / "gains.yaml").is_file()
    bad = subprocess.run([*cmd, "design", "--r", "-1"], capture_output=True, text=True, env=env, timeout=120)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and bad.stdout == ""


@pytest.mark.parametrize("value", ["-1e3", "-2.5E-3", "-inf", "-1000"])
def test_negative_rate_says_what_is_wrong_with_the_value(value, capsys):
    """A negative number in exponent form is a value, not an option ("expected one argument" before)."""
    assert exit_code(design_cli.main, ["--rate", value, "--no-figures"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    reason = f"--rate must be a positive finite number, got {value!r}"
    assert line == f"altitude-lqg design: error: argument --rate: {reason}"
