"""``servocon reproduce``: the report's numbers against the paper's, the files it writes, and the HTML page as
headless Chromium renders it.

The paper's numbers are typed in here from the paper (Blajer, Seifried & Kołodziejczyk 2015) and docs/paper-notes.md,
not taken from servocon.reproduce.paper, and are compared with the numbers *printed in the report*.
"""

from __future__ import annotations

import base64
import math
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import servocon.reproduce
from servocon.cli.app import app
from servocon.exceptions import ServoconError
from servocon.reproduce import browser, figures

# Eq. (29): 10^3 Y at l = 3 m, theta = -10, 0, 10 deg, with F counted towards -x (docs/paper-notes.md: the printed signs
# depend on the senses of F and Mw, which the paper does not state; tests/test_analysis.py shows which).
EQ_29 = {
    -10: [[-0.26681, 15.36501], [1.51316, -87.13928]],
    0: [[0.0, 0.0], [0.0, -90.90909]],
    10: [[-0.26681, -15.36501], [-1.51316, -87.13928]],
}
FIGURE_FILES = ["fig5_arm.png", "fig7_crane_load.png", "fig8_crane.png", "fig10_two_mass.png", "sect5_three_mass.png"]
NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


@pytest.fixture(scope="module")
def reproduction(tmp_path_factory):
    """One whole reproduction (about 8 s on 2 cores), shared by the tests of this module."""
    return servocon.reproduce.run(tmp_path_factory.mktemp("reproduce") / "out", progress=False)


@pytest.fixture(scope="module")
def tables(reproduction) -> dict[str, dict[str, list[str]]]:
    """The Markdown report's tables, ``{section title: {first cell: row}}``."""
    sections: dict[str, dict[str, list[str]]] = {}
    title = None
    for line in reproduction.markdown.read_text(encoding="utf-8").splitlines():
        if line.startswith("## "):
            title = line[3:]
        elif line.startswith("| ") and not line.startswith("|---"):
            cells = [c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", line)[1:-1]]
            assert cells[0] not in sections.setdefault(title, {}), f"two rows {cells[0]!r} in {title!r}"
            sections[title][cells[0]] = cells
    return sections


PAPER = "Numbers the paper states"
CLASSES = "Realization, index and flatness of each case"
ACCURACY = "What servocon adds: accuracy and verification"


def row(tables, quantity: str) -> list[str]:
    """The report's row of a stated number: [quantity, source, paper, servocon, difference, tolerance, agrees,
    note]."""
    return tables[PAPER][quantity]


def numbers_in(text: str) -> np.ndarray:
    return np.array([float(x) for x in re.findall(NUMBER, text)])


@pytest.mark.parametrize("theta", [-10, 0, 10])
def test_eq_29_in_the_report(tables, theta):
    cells = row(tables, f"10^3 Y, l = 3 m, theta = {theta} deg")
    printed = numbers_in(cells[3])
    # Paper and report print five decimals; the values differ by less than half a unit of the fifth
    # (test_analysis.py), so their roundings are at most one unit apart.
    assert printed == pytest.approx(np.ravel(EQ_29[theta]), abs=1.0001e-5)
    assert float(cells[4]) <= 5e-6  # the difference the report states, of the unrounded values
    assert cells[6] == "yes"


def test_48_degree_limit_in_the_report(tables):
    """Eq. (25), kappa = 0.5: Y = 0 where cos(beta) = 2 (1 - kappa) / (3 kappa) = 2/3, "c.a. 48 deg"."""
    cells = row(tables, "|theta2 - theta1| where Y changes sign, kappa = 0.5")
    (value,) = numbers_in(cells[3].replace("deg", ""))
    assert value == pytest.approx(math.degrees(math.acos(2 / 3)), abs=1e-4)  # printed with 4 decimals
    assert abs(value - 48.0) < 0.5  # the paper rounds to whole degrees
    cells = row(tables, "min Y over theta2 - theta1 in [-180, 180] deg, kappa = 1/3")
    assert numbers_in(cells[3].split()[0])[0] > 0  # "Y > 0 is assured"


def test_arm_internal_dynamics_in_the_report(tables):
    """Sect. 4.1: bounded internal dynamics without damping; with d = 0.2 N m s/rad the arm settles."""
    undamped = numbers_in(row(tables, "arm, d = 0: internal dynamics beta = theta2 - theta1")[3])
    damped = numbers_in(row(tables, "arm, d = 0.2 N m s/rad: internal dynamics beta = theta2 - theta1")[3])
    largest, early, late = undamped
    # Undamped (marginal, zero dynamics on the imaginary axis): the swing of beta after tau keeps its size
    # (backward Euler's numerical damping shrinks it by 1.3 % over 6 s); bounded, below 90 deg (measured 67).
    assert late == pytest.approx(early, rel=0.05) and largest < 90.0
    early, late = damped
    assert late < 0.1 * early  # measured 20 deg -> 0.6 deg in 6 s


def test_formulations_agree_as_the_paper_says(tables):
    """Sect. 4.1: the arm's results "are the same using any of the formulations" (ODE 13, DAE 15, DAE 18);
    Sect. 4.3: DAE (18) with scheme (20) gives "exactly the same" as eq. (32)."""
    dq, dT = numbers_in(row(tables, "arm, d = 0: ODE (13), DAE (15) and DAE (18) give the same results")[3])
    # Backward Euler at dt = 1 ms discretizes the internal dynamics differently in each formulation: they agree
    # to its global O(dt) error (measured 6.3e-3 rad of 3.3 rad, 1.3e-2 N m of 4.7 N m).
    assert dq < 0.02 and dT < 0.03
    dq, dF = numbers_in(row(tables, "two-mass, d = 0: DAE (18), scheme (20) against eq. (32)")[3])
    assert dq < 1e-12 and dF < 1.5e-3  # positions exact; F: the O(dt) kink error (test_solve.py)


@pytest.mark.parametrize("label", ["d_s = d_l = 0", "d_s = d_l = 50 N s/m"])
def test_crane_final_state_in_the_report(tables, label):
    """Sect. 4.2: q_f = [5 m, 1.5 m, 0], v_f = 0, u_f = [0 N, m_L g r_W = 98.1 N m] at t = tau = 3 s."""
    q = numbers_in(row(tables, f"crane, {label}: q(tau = 3 s)")[3])
    v = numbers_in(row(tables, f"crane, {label}: v(tau = 3 s)")[3])
    u = numbers_in(row(tables, f"crane, {label}: u(tau = 3 s)")[3])
    # Positions of a flat problem follow algebraically from y~, y~'' (eq. 21): exact to rounding.
    assert q == pytest.approx([5.0, 1.5, 0.0], abs=1e-9)
    # Backward Euler, dt = 1 ms: velocities within O(dt^2) (measured 8e-6 m/s); F has the O(dt) error of the
    # scheme at the kink of the inputs at tau (measured 0.47 N of the 480 N peak, 1e-3 relative).
    assert np.abs(v).max() < 1e-4
    assert abs(u[0]) < 1.0
    assert u[1] == pytest.approx(100.0 * 9.81 * 0.1, abs=1e-4)  # printed with 6 digits


def test_crane_damping_independence_in_the_report(tables):
    """Sect. 4.2: s(t), l(t), theta(t) do not depend on the damping: the difference is rounding."""
    cells = row(tables, "crane: max |q(d = 50) - q(d = 0)| over the run")
    assert float(cells[3]) < 1e-12


def test_two_mass_final_state_in_the_report(tables):
    """Sect. 4.3: q_f = [2.5 m, 3 m], v_f = 0, F_f = 0 at tau = 6 s without damping; not at rest with d = 10."""
    q = numbers_in(row(tables, "two-mass, d = 0: q(tau = 6 s)")[3])
    v = numbers_in(row(tables, "two-mass, d = 0: v(tau = 6 s)")[3])
    (F,) = numbers_in(row(tables, "two-mass, d = 0: u(tau = 6 s)")[3])
    assert q == pytest.approx([2.5, 3.0], abs=1e-12)
    assert np.abs(v).max() < 1e-5  # measured 1.6e-7
    assert abs(F) < 1.5e-3  # the O(dt) kink error of backward Euler (test_solve.py: measured 1e-3)
    (gap,) = numbers_in(row(tables, "two-mass, d = 10: |x1(tau) - 2.5 m|")[3].replace(" m", ""))
    assert gap > 1e-2  # "the steady state is not achieved after the maneuver is over" (measured 0.037 m)


@pytest.mark.parametrize(
    "quantity, r",
    [
        ("crane2d, d_s = d_l = 0: flatness order r", 4),
        ("two-mass, d = 0: flatness order r", 4),
        ("three-mass, d1 = d2 = 0: flatness order r", 6),
    ],
)
def test_flatness_orders_in_the_report(tables, quantity, r):
    cells = row(tables, quantity)
    assert int(cells[2]) == r and int(cells[3]) == r


@pytest.mark.parametrize(
    "case, realization, flat",
    [
        ("arm, d = 0", "orthogonal", "non-flat"),
        ("arm, d = 0.2 N m s/rad", "orthogonal", "non-flat"),
        ("crane2d, d_s = d_l = 0", "mixed", "flat (r = 4)"),
        ("crane2d, d_s = d_l = 50 N s/m", "mixed", "flat (r = 4)"),
        ("two-mass, d = 0", "tangential", "flat (r = 4)"),
        ("two-mass, d = 10 N s/m", "tangential", "non-flat"),
        ("three-mass, d1 = d2 = 0", "tangential", "flat (r = 6)"),
    ],
)
def test_classification_in_the_report(tables, case, realization, flat):
    """Realization and flatness as the paper states them (Sects. 4.1-4.3, 5); index 3 for orthogonal
    realization and above 3 otherwise (Sect. 3.1)."""
    classification = tables[CLASSES][case]
    assert classification[2] == realization and classification[4] == flat
    index = int(classification[6])
    assert index == 3 if realization == "orthogonal" else index > 3


def test_every_stated_number_agrees_and_every_solve_is_verified(reproduction, tables):
    assert reproduction.ok, reproduction.summary()
    assert "24 of 24 stated numbers agree" in reproduction.summary()
    accuracy = tables[ACCURACY]
    assert len(accuracy) == 1 + 7  # the header and one row per case
    assert all(cells[7] == "ok" for name, cells in accuracy.items() if name != "case")


def test_closed_forms_in_the_report(tables):
    """Eq. (32) and the three-mass chain: servocon's errors against the closed forms derived from Newton's laws."""
    two_mass = tables[ACCURACY]["two-mass, d = 0"]
    assert two_mass[3].startswith("eq. (32)")
    q_error, _, u_error = (numbers_in(c)[0] for c in two_mass[4:7])
    assert q_error < 1e-12  # positions: algebraic in y~ and y~''
    assert u_error < 1.5e-3  # backward Euler's O(dt) kink error in F
    chain = tables[ACCURACY]["three-mass, d1 = d2 = 0"]
    assert chain[3].startswith("flat solution")
    assert max(numbers_in(c)[0] for c in chain[4:7]) < 1e-12  # the flat route is pointwise: rounding only
    assert "identical" in row(tables, "two-mass flat solution x1, x1', F")[7]


def test_files_and_embedded_figures(reproduction):
    out = reproduction.out
    assert sorted(p.name for p in (out / "figures").iterdir()) == sorted(FIGURE_FILES)
    markdown = reproduction.markdown.read_text(encoding="utf-8")
    page = reproduction.html.read_text(encoding="utf-8")
    for name in FIGURE_FILES:
        assert f"](figures/{name})" in markdown
    embedded = re.findall(r'<img src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)
    # Every figure embedded, byte for byte the PNG file written beside the report.
    assert sorted(base64.b64decode(e) for e in embedded) == sorted(
        (out / "figures" / n).read_bytes() for n in FIGURE_FILES
    )
    # Self-contained: nothing to fetch, nothing to run.
    assert "<script" not in page and "http://" not in page and "https://" not in page
    # Written atomically: no temporary files left behind.
    assert not [p for p in out.rglob(".*")]


# The labels each figure must carry (a subset; every labelled axis is checked for a unit as well).
EXPECTED_LABELS = {
    "fig5_arm": {"angle [deg]", "β = θ2 - θ1 [deg]", "angular velocity [deg/s]", "torque T [N m]", "t [s]"},
    "fig7_crane_load": {"load position [m]", "x [m]", "z [m] (downward from the trolley)", "t [s]"},
    "fig8_crane": {"xT [m]", "l [m]", "θ [deg]", "xT' [m/s]", "θ' [deg/s]", "trolley force F [N]",
                   "winch torque Mw [N m]", "t [s]"},
    "fig10_two_mass": {"position [m]", "velocity [m/s]", "force F on m1 [N]", "error [m, N]", "t [s]"},
    "sect5_three_mass": {"position [m]", "velocity [m/s]", "force F on m1 [N]", "error [m, N]", "t [s]"},
}  # fmt: skip


def test_figures_label_every_axis_with_its_unit(reproduction):
    for draw in figures.FIGURES:
        drawn = draw(reproduction.runs)
        labels = {ax.get_ylabel() for ax in drawn.figure.axes} | {ax.get_xlabel() for ax in drawn.figure.axes}
        assert EXPECTED_LABELS[drawn.name] <= labels, (drawn.name, EXPECTED_LABELS[drawn.name] - labels)
        for ax in drawn.figure.axes:
            if not ax.get_lines():
                continue
            assert re.search(r"\[.+\]", ax.get_ylabel()), (drawn.name, ax.get_ylabel())
            if ax.get_xlabel():
                assert re.search(r"\[.+\]", ax.get_xlabel()), (drawn.name, ax.get_xlabel())
        texts = [t.get_text() for legend in drawn.figure.legends + [a.get_legend() for a in drawn.figure.axes]
                 if legend is not None for t in legend.get_texts()]  # fmt: skip
        assert figures.TAU_LABEL in texts, drawn.name  # the dotted line is explained


needs_chromium = pytest.mark.skipif(
    browser.find_chromium() is None,
    reason="Chromium is not installed (apt-get install chromium; .ci/run installs it): the page is not rendered",
)


@needs_chromium
def test_html_renders_every_figure_in_chromium(reproduction, tmp_path):
    from PIL import Image

    shot = browser.screenshot(reproduction.html, tmp_path / "report.png")
    with Image.open(shot) as image:
        assert image.size == browser.WINDOW
        assert np.asarray(image.convert("L")).std() > 10  # not a blank page
    images = browser.rendered_images(reproduction.html)
    assert len(images) == len(FIGURE_FILES)
    for image in images:
        assert image["complete"] and image["width"] > 0 and image["height"] > 0, image
    sizes = sorted((i["width"], i["height"]) for i in images)
    files = [Image.open(reproduction.out / "figures" / n) for n in FIGURE_FILES]
    assert sizes == sorted(f.size for f in files)


@needs_chromium
def test_the_browser_check_sees_a_broken_image(reproduction, tmp_path):
    """The check can fail: a figure whose data is cut off does not decode."""
    page = reproduction.html.read_text(encoding="utf-8")
    start = page.index("data:image/png;base64,") + len("data:image/png;base64,")
    broken = tmp_path / "broken.html"
    broken.write_text(page[:start] + "iVBORw0KGgoAAAAN" + page[page.index('"', start) :], encoding="utf-8")
    widths = [image["width"] for image in browser.rendered_images(broken)]
    assert widths[0] == 0 and all(w > 0 for w in widths[1:])


def test_cli_reproduce_prints_the_files_and_the_summary(monkeypatch, reproduction, tmp_path):
    calls = []

    def fake_run(out, progress=None):
        calls.append((out, progress))
        return reproduction

    monkeypatch.setattr(servocon.reproduce, "run", fake_run)
    result = CliRunner().invoke(app, ["reproduce", "--out", str(tmp_path / "x"), "--no-progress"])
    assert result.exit_code == 0, result.output
    assert calls == [(str(tmp_path / "x"), False)]
    assert f"written {reproduction.html}" in result.output and "24 of 24 stated numbers agree" in result.output


def test_cli_reproduce_strict_fails_on_a_disagreement(monkeypatch, reproduction):
    failing = servocon.reproduce.Reproduction(reproduction.out, reproduction.markdown, reproduction.html, [],
                                              [*reproduction.comparisons], [], reproduction.runs)  # fmt: skip
    failing.comparisons[0] = type(failing.comparisons[0])(**{**vars(failing.comparisons[0]), "ok": False})
    monkeypatch.setattr(servocon.reproduce, "run", lambda out, progress=None: failing)
    assert CliRunner().invoke(app, ["reproduce", "--no-progress"]).exit_code == 0
    assert CliRunner().invoke(app, ["reproduce", "--no-progress", "--strict"]).exit_code == 11


def test_unwritable_out_is_refused_before_any_work(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OSError, match="file"):
        servocon.reproduce.run(blocker / "out", progress=False)
    assert Path(blocker).read_text() == "x"


def test_missing_chromium_is_named_with_the_fix(monkeypatch, reproduction, tmp_path):
    monkeypatch.setattr(browser, "find_chromium", lambda: None)
    with pytest.raises(ServoconError, match="apt-get install --no-install-recommends chromium"):
        browser.screenshot(reproduction.html, tmp_path / "shot.png")
    assert not list(tmp_path.iterdir())  # no partial screenshot, no scratch directory left


def test_a_browser_that_renders_nothing_is_an_error(monkeypatch, reproduction, tmp_path):
    def silent(arguments, profile):
        return subprocess.CompletedProcess(arguments, 1, stdout="", stderr="crashed")

    monkeypatch.setattr(browser, "_run", silent)
    with pytest.raises(ServoconError, match="wrote no screenshot.*crashed"):
        browser.screenshot(reproduction.html, tmp_path / "shot.png")
    with pytest.raises(ServoconError, match="did not report the images.*crashed"):
        browser.rendered_images(reproduction.html)
    page = tmp_path / "page.txt"
    page.write_text("no page")
    with pytest.raises(ServoconError, match="not an HTML page"):
        browser.rendered_images(page)


def test_progress_bar_goes_to_stderr_and_can_be_switched_off(capsys):
    from servocon.reproduce import runner

    assert runner._progress(False, 3) is None
    bar = runner._progress(True, 3)
    runner._step(bar, "one step")
    bar.close()
    captured = capsys.readouterr()
    assert "servocon reproduce" in captured.err and "1/3" in captured.err and captured.out == ""
