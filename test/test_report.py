"""`altitude-lqg report`: the README's results tables are the render of docs/results.json, and a
CI-sized run of the same command reproduces that JSON's deterministic figures and the paper's claims.

When the code changes a figure on purpose, re-run `altitude-lqg report` (it rewrites the JSON and the
README's tables) instead of editing a number here: the bounds below are claims, not measurements,
except where a comment says "measured" (re-measure those with the report's output).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from altitude_lqg.cli import report as report_cli
from altitude_lqg.cli import report_sections as report
from altitude_lqg.plant.sensors import ONBOARD_SOURCES

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results.json"
README = ROOT / "README.md"
REL = 1e-4  # same seeds, same code: the CI run reproduces the committed figures up to BLAS rounding

# the paper's claims (section 5) that the Monte Carlo must meet
PAPER_OVERSHOOT_MAX = 0.20
PAPER_TRIM_TIME_MAX_S = 6.0
# identification of CI-sized runs (3 flights flown on the barometer), measured 0.016 %, 1.07 %, 0.49 %, 0.6 %
ID_TMAX_OVER_M_ERROR_MAX = 0.001  # pressure and SLAM, 0.1 %
ID_ZETA_OVER_M_ERROR_MAX = {"pressure": 0.02, "slam": 0.007}  # measured 1.7 % and 0.55 % (full run)
ID_SLAM_TAU_ERROR_MAX = 0.03  # measured 2.3 % (full run)
# the ceiling any integrating design reaches on (19) (T(0) = 1), measured +1.34 dB: the search must reach it
SEARCH_MARGIN_BELOW_CAP_DB = 0.02


def flat(obj: object, prefix: str = "") -> dict[str, object]:
    """Path -> leaf of a JSON object, so that pytest.approx compares nested results."""
    if isinstance(obj, dict):
        return {k: v for key, val in obj.items() for k, v in flat(val, f"{prefix}/{key}").items()}
    if isinstance(obj, list):
        return {k: v for i, val in enumerate(obj) for k, v in flat(val, f"{prefix}[{i}]").items()}
    return {prefix: obj}


def assert_reproduces(got: object, want: object) -> None:
    g, w = flat(got), flat(want)
    assert g.keys() == w.keys()
    numbers = {k for k, v in w.items() if isinstance(v, float)}
    assert {k: g[k] for k in numbers} == pytest.approx({k: w[k] for k in numbers}, rel=REL, abs=1e-9)
    assert {k: g[k] for k in w.keys() - numbers} == {k: w[k] for k in w.keys() - numbers}


@pytest.fixture(scope="module")
def committed() -> dict:
    return json.loads(RESULTS.read_text())


@pytest.fixture(scope="module")
def ci_run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """`altitude-lqg report --size ci` as CI runs it: a process of its own, so that single-threaded BLAS
    applies (in-process, pytest has loaded numpy with OpenBLAS threads: far slower on tiny matrices)."""
    out = tmp_path_factory.mktemp("report") / "results"
    argv = [sys.executable, "-m", "altitude_lqg.cli", "report", "--size", "ci", "--out", str(out), "--no-readme"]
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    proc = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=900)
    assert proc.returncode == 0, proc.stderr
    assert (out.with_name("results.md")).read_text().startswith("# Results")
    return {**json.loads(out.with_name("results.json").read_text()), "_dir": out.parent}


def test_readme_equals_the_render_of_the_committed_results() -> None:
    assert report_cli.check(RESULTS, README) == []
    assert set(report.readme_blocks(README.read_text())) == set(report.README_BLOCKS)
    # the long tables live in results.md, one section each, and the README links every one
    md = RESULTS.with_suffix(".md").read_text()
    for name in report.SECTIONS:
        assert f"\n## {name}\n" in md and f"(docs/results.md#{name})" in README.read_text(), name
    assert f"(docs/{report.FIGURE_DIR}/{report.FLIGHT_FIGURE})" in README.read_text()


def test_check_fails_when_a_readme_figure_or_block_differs(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    text = README.read_text()
    body = report.readme_blocks(text)["headline"]
    changed = body.replace("100.0 %", "99.0 %", 1)
    assert changed != body
    bad = tmp_path / "README.md"
    bad.write_text(text.replace(body, changed))
    assert report_cli.main(["--check", "--out", str(RESULTS.with_suffix("")), "--readme", str(bad)]) == 1
    assert "results:headline --> differs" in capsys.readouterr().err
    bad.write_text(text.replace("<!-- results:headline -->", "<!-- headline -->"))
    assert any("results:headline --> is missing" in p for p in report_cli.check(RESULTS, bad))
    # the Markdown page and the figure are checked too: a copy of the results with one figure changed
    data = json.loads(RESULTS.read_text())
    data["flight"]["figures"]["step"]["overshoot_pct"] += 1.0
    other = tmp_path / "results.json"
    other.write_text(json.dumps(data))
    (tmp_path / "results.md").write_text(RESULTS.with_suffix(".md").read_text())
    (tmp_path / report.FIGURE_DIR).mkdir()
    figure = RESULTS.parent / report.FIGURE_DIR / report.FLIGHT_FIGURE
    (tmp_path / report.FIGURE_DIR / report.FLIGHT_FIGURE).write_bytes(figure.read_bytes())
    problems = report_cli.check(other, README)
    assert any("results.md differs" in p for p in problems), problems
    assert any("flight.png shows other figures" in p for p in problems), problems


def test_ci_run_draws_the_readme_figure_of_the_same_flight(ci_run: dict, committed: dict) -> None:
    """The CI size flies the demo's flight as the full run does (one vehicle, the same seed): the same figures,
    and its PNG carries them."""
    assert_reproduces(ci_run["flight"], committed["flight"])
    assert report.figure_differences(ci_run["_dir"] / report.FIGURE_DIR, ci_run) == []


def test_check_rejects_a_ci_sized_results_file(tmp_path: Path, committed: dict) -> None:
    small = tmp_path / "results.json"
    small.write_text(json.dumps({**committed, "size": {**committed["size"], "name": "ci"}}))
    problems = report_cli.check(small, README)
    assert problems and "'ci' run" in problems[0]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--size", "huge"], "--size must be one of full, ci"),
        (["--sections", "design,bogus"], "--sections: unknown bogus"),
        (["--check", "--out", "/nonexistent/results"], "cannot read results /nonexistent/results.json"),
        (["--readme", "/nonexistent/README.md"], "cannot read README /nonexistent/README.md"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv: list[str], message: str, capsys: pytest.CaptureFixture) -> None:
    assert report_cli.main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_a_subset_run_never_drops_the_other_sections(tmp_path: Path, committed: dict, capsys) -> None:
    """A results file of another size is refused before any computation (it used to be replaced by the
    subset alone); one written before a size field existed counts that field as its default."""
    out = tmp_path / "results"
    ci_sized = {**committed, "size": {**committed["size"], "name": "ci", "step_seeds": 4}}
    out.with_name("results.json").write_text(json.dumps(ci_sized))
    assert report_cli.main(["--sections", "fused", "--out", str(out), "--no-readme"]) == 2
    err = capsys.readouterr().err
    assert "another size" in err and err.count("\n") == 1
    assert json.loads(out.with_name("results.json").read_text()) == ci_sized  # untouched
    older = {k: v for k, v in committed["size"].items() if k != "fused_draws"}
    assert {**report.SIZES["full"].__dict__, **older} == report.SIZES["full"].__dict__


def test_committed_results_are_the_full_run_with_every_gust_case(committed: dict) -> None:
    assert committed["size"] == {**report.dataclasses.asdict(report.SIZES["full"])}
    cases = {(g["amplitude_mps"], g["duration_s"]) for g in committed["gusts"]["gusts"]}
    assert cases == {(a, d) for a in (1.0, 2.0, 4.0) for d in (0.5, 2.0, 5.0)}
    rows = [ln for ln in report.render_gusts(committed["gusts"]).splitlines() if ln[:3] in ("| 0", "| 1", "| 2", "| 4")]
    assert len(rows) == 9 + 3  # every gust case and the three turbulence intensities


def test_ci_run_reproduces_the_closed_loop_monte_carlo(ci_run: dict, committed: dict) -> None:
    got, want = ci_run["closed-loop"], committed["closed-loop"]
    assert_reproduces(got, want)
    lq = got["lqg_ltr"]
    assert lq["draws"] == 1016 and lq["stable_fraction"] == 1.0 and lq["trimmed_fraction"] == 1.0
    assert lq["overshoot_max"] <= PAPER_OVERSHOOT_MAX
    assert lq["trim_time_max_s"] <= PAPER_TRIM_TIME_MAX_S
    assert got["baseline"]["stable_fraction"] == 1.0


def test_ci_run_reproduces_the_design_and_the_search(ci_run: dict, committed: dict) -> None:
    got, want = dict(ci_run["design"]), dict(committed["design"])
    got_search, want_search = got.pop("search"), want.pop("search")
    assert_reproduces(got, want)
    # the paper's design meets (14a) and (14b) and fails (15) and (19) on both loops
    for kind in ("continuous", "sampled"):
        assert [got["bounds"][b][kind]["passed"] for b in ("14a", "14b", "15", "19")] == [True, True, False, False]
    assert got["corners_stable"]["continuous"] and got["corners_stable"]["sampled"]
    assert all(got["multirate_corners_stable"].values())
    # a coarser search grid in CI: it must still meet every bound up to the DC ceiling of (19)
    for s in (got_search, want_search):
        assert s["all_met"]
        assert s["dc_cap_19_db"] - SEARCH_MARGIN_BELOW_CAP_DB <= s["worst_margin_db"] <= s["dc_cap_19_db"] + 1e-6
        assert s["corners_overshoot_pct"] <= 20.0 and s["nominal_overshoot_pct"] <= 5.0


def test_ci_run_reproduces_the_gusts(ci_run: dict, committed: dict) -> None:
    assert_reproduces(ci_run["gusts"]["gusts"], committed["gusts"]["gusts"])


def test_ci_run_recomputes_the_turbulence_within_its_spread(ci_run: dict, committed: dict) -> None:
    """Other realisations (5 against 20: the wind is drawn for the whole batch): each mean within 3.29 standard
    errors of the difference of the two means (99.9 %), each maximum within the full run's largest plus that."""
    got, want = ci_run["gusts"], committed["gusts"]
    n_ci, n_full = got["turbulence_realisations"], want["turbulence_realisations"]
    assert n_ci < n_full
    for g, w in zip(got["turbulence"], want["turbulence"], strict=True):
        assert g["sigma_mps"] == w["sigma_mps"]
        for kind in ("lqg_ltr", "baseline"):
            a, b = g[kind], w[kind]
            for stat in ("peak", "rms"):
                se = math.hypot(a[f"{stat}_std_m"] / math.sqrt(n_ci), b[f"{stat}_std_m"] / math.sqrt(n_full))
                assert abs(a[f"{stat}_mean_m"] - b[f"{stat}_mean_m"]) <= 3.29 * se, (g["sigma_mps"], kind, stat)
            assert a["peak_max_m"] <= b["peak_max_m"] + 3.29 * b["peak_std_m"], (g["sigma_mps"], kind)


def test_ci_step_seeds_lie_inside_the_committed_spread(ci_run: dict, committed: dict) -> None:
    """Seeds 1..4 of the CI run are seeds 1..4 of the full run's 1..10: their range lies inside it."""
    got, want = ci_run["steps"], committed["steps"]
    assert set(got["seeds"]) < set(want["seeds"])
    pairs = [(got["design_1m"][k], want["design_1m"][k]) for k in got["design_1m"]]
    pairs += [(got[s][c][k], want[s][c][k]) for s in ("step_1m", "step_5m") for c in got[s] for k in got[s][c]]
    for g, w in pairs:
        assert w["min"] * (1 - REL) <= g["min"] and g["max"] <= w["max"] * (1 + REL)
    # no steady error beyond the barometer drift, and the 5 m step settles without overshooting 1 %
    assert want["design_1m"]["steady_error_m"]["max"] < 0.05
    assert want["step_5m"]["lqg_ltr"]["overshoot"]["max"] < 0.01


def test_ci_identification_meets_the_targets(ci_run: dict, committed: dict) -> None:
    """3 flights against the full run's 10 (other noise: a batch's sensors share one stream): the targets, and
    each error's maximum within 2x the full run's or 1e-4 (a fit's error of 0.01 % is its noise floor: SLAM's
    Tmax/m came out 4.3e-5 against the full run's 2.5e-5), the flags in the same proportion."""
    d, full = ci_run["identification"], committed["identification"]
    for source in ONBOARD_SOURCES:
        for key in ("tmax_over_m_error_max", "zeta_over_m_error_max", "tau_error_max"):
            assert d[source][key] <= max(2.0 * full[source][key], 1e-4), (source, key)
        for key in ("tau_flagged", "zeta_flagged", "tau_ci_holds"):
            share = full[source][key] / full["flights"]
            if share in (0.0, 1.0):  # all or none of the full run's: the same in the CI's
                assert d[source][key] == share * d["flights"], (source, key)
    for source in ("pressure", "slam"):
        assert d[source]["tmax_over_m_error_max"] <= ID_TMAX_OVER_M_ERROR_MAX
        assert d[source]["zeta_over_m_error_max"] <= ID_ZETA_OVER_M_ERROR_MAX[source]
    assert d["slam"]["tau_error_max"] <= ID_SLAM_TAU_ERROR_MAX
    assert d["slam"]["tau_ci_holds"] == d["flights"]
    # 1 m of GPS noise at 5 Hz cannot resolve tau or zeta/m in a minute: every flight says so
    assert d["gps"]["tau_flagged"] == d["gps"]["zeta_flagged"] == d["flights"]


# a batch's take-off hold couples its vehicles a little: a draw flown in a batch of 57 (the CI's) and in one of
# 512 (the full run's) differ by up to 1.2e-4 of a figure (measured on the barometer case's corners)
BATCH_REL = 1e-3


def assert_within_full_run(ci: dict, full: dict, label: str) -> None:
    """A summary over the corners and the first draws (the CI run's) against the same summary over the corners
    and every draw (the full run's, the same plants and noise streams first): a maximum may not exceed the full
    run's, nor a minimum fall below it, nor a count or a miss exceed it; the full run's median lies inside the
    smaller run's 99.9 % median interval; the rest (settings) is equal. Every key has its rule."""
    assert ci.keys() == full.keys(), label
    n_ci, n_full = ci["draws"], full["draws"]
    assert 16 < n_ci < n_full, label
    for key, want in full.items():
        got, where = ci[key], f"{label}: {key} = {ci[key]} (full run {want})"
        if key == "draws" or key.endswith("_median_interval"):
            continue
        if want is None or got is None:  # no finite value (no draw settled): none in the full run, none in the CI
            assert want is not None or got is None, where
            continue
        if key.endswith("_median"):
            lo, hi = ci[key + "_interval"]
            assert lo - abs(lo) * BATCH_REL - 1e-9 <= want <= hi + abs(hi) * BATCH_REL + 1e-9, where
        elif key.endswith("_p99"):  # the 99th percentile of 57 is near their maximum: bounded by the full maximum
            assert got <= full[key.removesuffix("_p99") + "_max"] * (1 + BATCH_REL) + 1e-9, where
        elif key.endswith(("_max", "_max_m")):  # e.g. frame_error_abs_max_m
            assert got <= want + abs(want) * BATCH_REL + 1e-9, where
        elif key.endswith(("_min", "_min_m")):
            assert got >= want - abs(want) * BATCH_REL - 1e-9, where
        elif key.endswith("_fraction"):  # the CI's misses are some of the full run's
            assert round((1 - got) * n_ci) <= round((1 - want) * n_full), where
        elif isinstance(want, int):  # counts (totals, draws not trimmed / settled / landed, incomplete)
            assert got <= want, where
        else:
            assert got == want, where


def test_ci_run_recomputes_every_fused_table(ci_run: dict, committed: dict) -> None:
    """The CI size flies the corners and 40 draws of every fused case (the full run: 1000), the 5 m steps and
    the two minutes of hover; the corner table is taken from those flights (the full run flies it alone)."""
    got, want = ci_run["fused"], committed["fused"]
    assert_reproduces(got["flown"], want["flown"])
    assert got["scenario"] == want["scenario"]
    g, w = flat(got["monte_carlo"]), flat(want["monte_carlo"])
    assert g.keys() == w.keys()
    for k, v in w.items():
        assert g[k] == (pytest.approx(v, rel=BATCH_REL, abs=1e-9) if isinstance(v, float) else v), k
    assert [c["case"] for c in got["monte_carlo_draws"]] == [c["case"] for c in want["monte_carlo_draws"]]
    labels = ("case", "sources", "reference")
    for c, f in zip(got["monte_carlo_draws"], want["monte_carlo_draws"], strict=True):
        assert {k: c[k] for k in labels} == {k: f[k] for k in labels}
        rest = [{k: v for k, v in m.items() if k not in labels} for m in (c, f)]
        assert_within_full_run(*rest, c["case"])
    for key in ("steps_5m", "gps_reference_minute", "gps_alone_minute"):
        assert got[key]["scenario"] == want[key]["scenario"], key
        assert_within_full_run(got[key]["all"], want[key]["all"], key)
        for k, v in flat(want[key]["corners"]).items():
            gv = flat(got[key]["corners"])[k]
            assert gv == (pytest.approx(v, rel=BATCH_REL, abs=1e-9) if isinstance(v, float) else v), (key, k)


def test_fused_claims_the_readme_states(committed: dict) -> None:
    """What the README's fused tables claim, with bounds close to the measured values (the open targets
    are stated as open there and here: GPS alone, and the settling after the take-off with the barometer alone)."""
    d = committed["fused"]
    assert all(m > 0 for kind in d["bounds_db"].values() for m in kind.values())  # the four bounds met
    for f in d["flown"]:  # targets PM >= 30 deg, GM >= 6 dB at all corners, with each source's latency
        # (measured 28.8-57.8 deg: SLAM alone 28.8 and every source 29.2 miss it by 1.2 and 0.8 deg; GM >= 8.5
        # dB), and the noise targets (SLAM alone's 0.01 is not met either: 0.0108, README)
        missed = f["name"] in ("slam", "all, pressure reference")
        assert f["stable"] and f["gain_margin_upper_db"] >= 8.4 and f["gain_margin_lower_db"] <= -19.0, f["name"]
        assert f["meets_margins"] == (not missed) and (f["phase_margin_deg"] >= 30.0) == (not missed), f["name"]
        assert f["phase_margin_deg"] >= 28.8 and (f["meets"] or missed), f["name"]
    rows = {m["case"]: m for m in d["monte_carlo"]}
    for case, _, _ in report.FUSED_CASES[:3]:  # every source present, each reference
        m = rows[case]
        assert m["stable_fraction"] == 1.0
        assert m["hover_own_rms_m_max"] <= 0.0045  # target 5 cm (GPS reference); measured 0.40-0.43 cm
        assert m["hover_rms_m_max"] <= 0.008  # targets 3.5 cm (barometer), 2 cm (SLAM); measured 0.49-0.76 cm
        assert m["frame_error_abs_max_m"] <= 0.007  # measured 0.33-0.67 cm
        assert m["overshoot_max"] <= 0.022  # target 10 %; measured 2.0-2.1 %
        assert m["takeoff_overshoot_max"] <= 0.008  # measured 0.7 %
        assert m["gated_max"] == m["model_resets_max"] == m["frame_resets_max"] == m["faults_max"] == 0
        assert m["trim_s_max"] <= 0.1 and m["not_trimmed"] == 0  # targets 2 s, 1 s; measured 0 s (never out)
        assert m["step_settle_s_max"] <= 0.1 and m["step_not_settled"] == 0  # target 1 s; measured 0 s
    for case in ("GPS reference, barometer fused", "GPS reference, barometer and SLAM fused", "barometer alone",
                 "SLAM alone"):  # issue 10's noise cases (GPS with the barometer) and the default
        m = rows[case]
        # targets 0.02, 0.01 SLAM alone (not met: 0.0115); measured 0.0103-0.0118
        assert m["u_std_max"] <= {"barometer alone": 0.0105, "GPS reference, barometer fused": 0.0107}.get(case, 0.012)
        assert m["u_step_max_max"] <= 0.0034  # target 0.02; measured 0.0023-0.0033
        assert m["u_hf_fraction_max"] <= 0.086  # target 10 %; measured 7.4-8.5 %
        assert m["not_landed"] == 0 and m["landing_s_max"] <= 6.0  # measured 5.1-5.9 s
        # never at the in-flight limits while airborne, but with GPS the reference and only the barometer
        # fused: 31 take-off commands at the maximum on a corner (**not met**; 0 before the schedule)
        assert m["limit_samples_max"] == (31 if case == "GPS reference, barometer fused" else 0), case
    pg = rows["GPS reference, barometer fused"]
    assert pg["hover_rms_m_max"] <= 0.032 and pg["overshoot_max"] <= 0.06  # measured 3.1 cm, 5.8 %
    assert rows["barometer alone"]["overshoot_max"] <= 0.05  # target 10 % worst; measured 4.9 %
    assert rows["barometer alone"]["takeoff_overshoot_max"] <= 0.028  # target 10 %; measured 2.7 % (was 5.7 %)
    # the 16 corners and 1000 draws (issue 9 and 10's targets are over both)
    draws = {m["case"]: m for m in d["monte_carlo_draws"]}
    assert all(m["draws"] == 1016 for m in draws.values())
    for case, _, _ in report.FUSED_CASES[:3]:
        m = draws[case]
        assert m["stable_fraction"] == 1.0 and m["not_landed"] == 0
        assert m["hover_own_rms_m_max"] <= 0.0055 and m["hover_rms_m_max"] <= 0.015  # measured 0.52, 0.61-1.47 cm
        assert m["overshoot_max"] <= 0.032 and m["takeoff_overshoot_max"] <= 0.014  # measured 2.0-3.1, 0.9-1.4 %
        assert m["trim_s_max"] <= 0.1 and m["not_trimmed"] == 0  # targets 2 s, 1 s; measured 0-0.07 s
        assert m["step_settle_s_max"] <= 0.1 and m["step_not_settled"] == 0  # target 1 s; measured 0 s
        assert m["u_std_max"] <= 0.012 and m["u_hf_fraction_max"] <= 0.106  # measured 0.0118-0.0119, 9.7-10.5 %
        assert m["model_resets_max"] == m["frame_resets_max"] == m["faults_max"] == 0 and m["gated_max"] <= 2
    # at an in-flight limit while airborne: GPS alone 109 (no target); with the scheduled default also a few
    # take-off commands with the barometer the most precise source and on one draw with every source (**not
    # met**: 0 before the schedule)
    limits = {"GPS alone": 109, "GPS reference, barometer fused": 36, "barometer alone": 10,
              "GPS reference, barometer and SLAM fused": 2}
    for m in draws.values():
        assert m["limit_samples_max"] == limits.get(m["case"], 0), m["case"]
        assert m["not_landed"] == 0, m["case"]
    for case in ("barometer alone", "SLAM alone", "GPS reference, barometer fused"):  # issue 10's noise cases
        m = draws[case]  # targets 0.02 / 0.01 / 0.02, 0.02, 10 %: measured 0.0108-0.0149, 9.5-9.9 % above 10 Hz
        assert m["u_std_max"] <= 0.015 and m["u_step_max_max"] <= 0.0055 and m["u_hf_fraction_max"] <= 0.1, case
    assert draws["barometer alone"]["overshoot_max"] <= 0.07  # target 10 %; measured 6.6 %
    assert draws["barometer alone"]["takeoff_overshoot_max"] <= 0.032  # target 10 %; measured 3.0 % (was 6.3 %)
    # open: within 5 cm 1 s after the take-off trajectory (barometer alone 21.0 s, GPS with the barometer
    # 21.1 s on the worst draw over a hover that lasts until the step at 30 s: the barometer's 5 cm noise)
    assert 15 < draws["barometer alone"]["trim_s_max"] < 25
    # GPS alone's 10 s window of this scenario (no target: the minute of hover below is issue 9's): 99.6 %
    assert 0.99 <= draws["GPS alone"]["stable_fraction"] < 1.0
    # open (issue 9 and 10 targets not met), asserted as measured so that a change shows
    # GPS alone (its fix and Doppler velocity): every corner stable, RMS about its own mean 22.1 cm over the
    # 10 s window (target 0.3 m; 13.4 cm with its trim learnt ten times slower, which left the heaviest corner
    # 1 m low); its 1 m step overshoots 72.1 % on the corners, 104 % over the draws, 99.2 % of the draws stable
    # in this scenario (docs/results.json fused.monte_carlo / monte_carlo_draws; no target for this loop)
    assert rows["GPS alone"]["stable_fraction"] == 1.0 and rows["GPS alone"]["hover_own_rms_m_max"] <= 0.23
    # issue 9's GPS-alone target over a minute of hover (`evaluate ... --sources gps --hover-s 60`): stable
    # everywhere, RMS about its own mean 0.284 m on the worst draw (target 0.3; 99th percentile 0.253,
    # median 0.129: the filter's own 0.14 m, the information 1 m fixes and 0.1 m/s Doppler at 5 Hz give),
    # every draw within 1 m + the frame zero's std (0.229 m: the take-off waits for takeoff_frame_std_m);
    # the frame error within 2 std in 94.78 %, shown but not a GPS-alone target (the 95 % is the GPS
    # reference's with every source fused, below; the hover mean's error, home and wander, is 0.238 m std,
    # for which 2 home std cover 94.6 %). Before the lift-off moved the frame to the GPS home: 0.345 m, 1
    # draw beyond the bound, 98.4 % (the hover had not reached the home's frame)
    # issue 10's 5 m steps (every source fused, barometer reference) on the corners and the 1000 draws: no
    # command at an in-flight limit, overshoot 0.4-0.7 % (target 10 %), both steps within 5 cm as their
    # trajectories end (target 1 s), climb and descent at up to 1.46 / 0.96 m/s (targets 1.5 / 1.0: the
    # reference cruises at 80 % of them, rate_margin). Before the margin and the 1.5 cm leash: 1.80 / 1.20
    # m/s, and 7 of 1016 step-downs within 5 cm only up to 3.5 s after their trajectory
    for plants, st in d["steps_5m"].items():
        if plants == "scenario":
            continue
        assert st["stable_fraction"] == 1.0 and st["not_landed"] == 0, plants
        assert st["limit_samples_max"] == 0 and st["overshoot_max"] <= 0.007, plants
        assert st["step_settle_s_max"] <= 0.1 and st["step_not_settled"] == 0, plants
        assert st["step_down_overshoot_max"] <= 0.008 and st["step_down_not_settled"] == 0, plants
        assert st["step_down_settle_s_max"] <= 0.1 and st["step_down_settle_over_1s"] == 0, plants
        assert 1.4 < st["climb_rate_mps_max"] <= 1.45 and 0.9 < st["descent_rate_mps_max"] <= 0.97, plants
    gm = d["gps_alone_minute"]
    assert gm["corners"]["stable_fraction"] == gm["all"]["stable_fraction"] == 1.0
    assert gm["all"]["draws"] == 1016 and gm["all"]["incomplete"] == 0
    # (re-measured with the quicker GPS trim: own RMS 0.226 m on the corners, 0.289 m / 0.240 m worst / 99th
    # percentile over the draws; one draw of 1016 beyond 1 m + the frame zero's std (**not met**); the frame
    # error within 2 std in 96.0 %)
    assert gm["corners"]["own_rms_m_max"] <= 0.23 and gm["corners"]["within_error_bound_fraction"] == 1.0
    assert gm["all"]["own_rms_m_max"] <= 0.29 and gm["all"]["own_rms_m_p99"] <= 0.245
    assert gm["all"]["within_error_bound_fraction"] >= 0.999
    assert 0.955 <= gm["all"]["frame_within_2sigma_fraction"] < 0.965
    assert 0.2 < gm["all"]["frame_std_m_max"] <= 0.25
    # issue 9's GPS reference with every source fused over a minute (`evaluate --estimator fused --source gps
    # --hover-s 60`): stable, RMS about its own mean 0.50 cm on the worst draw (target 5 cm), |z - setpoint|
    # 2.3 cm, the frame error (0.85 cm at most) within 2 std in every draw (the reported std is the GPS
    # home's, 0.378 m from 7 fixes: a loose test), drift 0.54 cm
    gr = d["gps_reference_minute"]
    for plants in ("corners", "all"):
        assert gr[plants]["stable_fraction"] == 1.0 and gr[plants]["incomplete"] == 0, plants
        assert gr[plants]["own_rms_m_max"] <= 0.006 and gr[plants]["error_abs_max_m"] <= 0.025, plants
        assert gr[plants]["frame_within_2sigma_fraction"] == 1.0, plants
        assert gr[plants]["frame_error_abs_max_m"] <= 0.01 and gr[plants]["drift_abs_max_m"] <= 0.007, plants
    assert gr["all"]["draws"] == 1016



def test_ci_run_reproduces_the_fused_gust_figures(ci_run: dict, committed: dict) -> None:
    """The CI size flies one noise seed of the gust grid: its figures are the full run's first seed's (the means
    over the full run's seeds are the README's)."""
    got, want = ci_run["fused-gusts"]["sets"], committed["fused-gusts"]["sets"]
    assert set(got) == set(want) == set(report.GUST_SETS)
    for name in want:
        assert_reproduces(got[name]["seed0"], want[name]["seed0"])
        assert_reproduces(got[name]["calm_command_std"], want[name]["calm_command_std"])
        assert_reproduces(got[name]["turbulence"], want[name]["turbulence"])


def test_fused_gust_claims_the_readme_states(committed: dict) -> None:
    """The README's statements on issue 24's targets, from the committed fused-gusts section (5 seeds)."""
    sets = committed["fused-gusts"]["sets"]

    def worst(name: str, key: str) -> float:
        return max(r[key] for r in sets[name]["gusts"])

    every = sets["all"]
    assert worst("all", "corners_peak_ratio") <= 0.95  # measured 0.94 (0.92 against the cascade without its HTE)
    above = sorted(round(r["peak_ratio"], 2) for r in every["gusts"] if r["peak_ratio"] > 1.0)
    assert len(above) == 3 and above[0] >= 1.1  # the nominal plant: 6 of 9 rows below the cascade; 1.13-1.31x
    assert 1.25 <= worst("all", "peak_ratio") <= 1.35  # 1 m/s gusts: 1.31x, not met
    assert 1.35 <= worst("slam", "peak_ratio") <= 1.45 and worst("slam", "corners_peak_ratio") <= 1.25  # 1.22
    assert worst("px4", "peak_ratio") <= 1.2 and worst("px4", "corners_peak_ratio") <= 0.8
    assert 2.7 <= worst("barometer", "peak_ratio") <= 2.9 and worst("barometer", "corners_peak_ratio") <= 1.9  # 1.87
    assert every["calm_command_std"][1] <= 0.012 and 0.01 < sets["slam"]["calm_command_std"][1] <= 0.012
    assert sets["barometer"]["calm_command_std"][1] <= 0.0115
    cascade = every["baseline_calm_command_std"]
    assert every["calm_command_std"][1] <= 0.4 * cascade["slam"][1]  # a quarter to a third of the cascade's
    g42 = next(r for r in every["gusts"] if (r["amplitude_mps"], r["duration_s"]) == (4.0, 2.0))
    assert g42["peak_m"] <= 0.115 and g42["baseline"]["slam"]["peak_m"] >= 0.15
    light = every["turbulence"][0]["rms_mean_m"] / every["baseline_turbulence"]["slam"][0]["rms_mean_m"]
    assert 1.9 <= light <= 2.1  # the lightest turbulence, not met
    assert every["turbulence"][2]["rms_mean_m"] < every["baseline_turbulence"]["slam"][2]["rms_mean_m"]


def test_readme_gps_alone_figures_are_the_committed_ones(committed: dict) -> None:
    """The README's prose on GPS alone quotes the committed fused tables (it once kept 67.7 % after the table
    said 72.1 %)."""
    d = committed["fused"]
    corners = next(m for m in d["monte_carlo"] if m["case"] == "GPS alone")
    draws = next(m for m in d["monte_carlo_draws"] if m["case"] == "GPS alone")
    minute = d["gps_alone_minute"]["all"]
    text = " ".join(README.read_text().split())
    within = round(minute["within_error_bound_fraction"] * minute["draws"])
    for phrase in (
        f"overshooting up to {100 * corners['overshoot_max']:.1f} %",
        f"by up to {100 * corners['overshoot_max']:.1f} % on the 16 corners and {100 * draws['overshoot_max']:.1f} %",
        f"{100 * minute['own_rms_m_median']:.1f} cm in the median and {100 * minute['own_rms_m_max']:.1f} cm on the "
        f"worst draw (target 0.3 m; 99th percentile {100 * minute['own_rms_m_p99']:.1f} cm)",
        f"{within} of the {minute['draws']} draws",
        f"within 2 std of its home in {100 * minute['frame_within_2sigma_fraction']:.2f} %",
        f"at most {100 * minute['drift_abs_max_m']:.1f} cm over the draws",
    ):
        assert phrase in text, phrase

