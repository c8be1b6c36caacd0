"""The `design` command: JSON keys, gains file, figures, exit status 2 with one line on bad input."""

import io
import json
import os
import subprocess
import sys
from contextlib import redirect_stdout

import numpy as np
import pytest

from altitude_lqg import design_cli
from altitude_lqg.cli_common import exit_code
from altitude_lqg.gains_io import load_gains_file
from altitude_lqg.model import load_plant
from altitude_lqg.robustness import analyse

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
    from altitude_lqg.design_figures import write_figures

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
