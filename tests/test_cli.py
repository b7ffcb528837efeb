"""The command line's habits (fem_granular/cli/): ``--set`` overrides, ``theory`` on a run
folder and ``--json``, ``oscillon --json``, ``--frames A:B:STEP``, the default outputs of
``montage`` and of the figure commands, the top-level help, and counts in the right number.

The runs here are tiny (a disk of radius 6 or 15, h = 0.6, one to four steps: about 1 s of
CPU each); the radial oscillon is solved on the coarse R = 30, h = 0.5 (2 s). Rendering
(montage, movie) needs the ``render`` extra and is skipped without it.
"""

from __future__ import annotations

import importlib.util
import json
import math
import re
import shlex
import sys
from pathlib import Path

import pytest
from conftest import FIG2_MODEL

from fem_granular import amplitude
from fem_granular.case import load_case
from fem_granular.cli import DESCRIPTION, EPILOG, main, parser
from fem_granular.cli.common import count
from fem_granular.runfolder import FrameSelectionError, select_frames

needs_render = pytest.mark.skipif(importlib.util.find_spec("pyvista") is None,
                                  reason="rendering needs the 'render' extra")

#: The Fig. 2 model in a disk (radius 6 by default): steps of 0.5, a frame every 0.5.
TINY = "[model]\n" + "".join(f"{k} = {v!r}\n" for k, v in FIG2_MODEL.items()) + """
[container]
shape = "disk"
radius = {radius}

[mesh]
h = 0.6

[initial]
{initial}

[time]
dt = 0.5
t_end = {t_end}

[output]
folder = "unused"
save_every = 0.5
"""


def write_case(path: Path, *, radius: float = 6.0, t_end: float = 2.0,
               initial: str = 'psi = "noise"\namplitude = 0.01') -> Path:
    path.write_text(TINY.format(radius=radius, t_end=t_end, initial=initial))
    return path


@pytest.fixture(scope="module")
def case_file(tmp_path_factory) -> Path:
    return write_case(tmp_path_factory.mktemp("case") / "tiny.toml")


@pytest.fixture(scope="module")
def runs(tmp_path_factory, case_file) -> tuple[Path, Path]:
    """Two finished runs of the tiny case: as written (5 frames) and with gamma = 1.9."""
    root = tmp_path_factory.mktemp("runs")
    assert main(["run", str(case_file), "-o", str(root / "a"), "-q"]) == 0
    assert main(["run", str(case_file), "-o", str(root / "b"), "-q",
                 "--set", "model.gamma=1.9"]) == 0
    return root / "a", root / "b"


def _json(capsys) -> dict:
    """stdout as ONE JSON document: json.loads fails if anything else was printed."""
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    return json.loads(out)


# ----------------------------------------------------------------------------- --set


def test_set_overrides_reach_the_run_folders_case(tmp_path, case_file, capsys):
    """A number, a quoted string and a second key of one section, all in case.toml."""
    folder = tmp_path / "run"
    assert main(["run", str(case_file), "-o", str(folder), "-q",
                 "--set", "model.gamma=1.81", "--set", 'initial.psi="flat"',
                 "--set", "output.save_every=1.0", "--set", "model.mu=0.5"]) == 0
    case = load_case(folder / "case.toml")
    assert (case.model.gamma, case.model.mu) == (1.81, 0.5)
    assert case.model.eta == pytest.approx(2.78, rel=1e-15)  # the rest of [model] is kept
    assert case.initial.psi == "flat" and case.output.save_every == 1.0
    # t_end = 2 saved every 1.0: frames at t = 0, 1, 2 (the override took effect in the run)
    assert len(list((folder / "frames").glob("frame_*.vtu"))) == 3
    assert "3 frames" in capsys.readouterr().out


def test_set_t_end_keeps_the_case_files_save_every(tmp_path, capsys):
    """save_every = 0.5 written in a case with t_end = 10 (so equal to t_end/20) stays 0.5
    under --set time.t_end=2: frames at 0, 0.5, ..., 2. The old rule took it for the default
    and made it 0.1, which is not a whole number of steps of dt = 0.5: exit 2."""
    case = write_case(tmp_path / "ten.toml", t_end=10.0)
    folder = tmp_path / "run"
    assert main(["run", str(case), "-o", str(folder), "-q", "--set", "time.t_end=2"]) == 0
    assert load_case(folder / "case.toml").output.save_every == 0.5
    assert len(list((folder / "frames").glob("frame_*.vtu"))) == 5


def test_a_repeated_set_keeps_the_last(case_file, capsys):
    assert main(["theory", str(case_file), "--json", "--set", "model.gamma=1.7",
                 "--set", "model.gamma=1.81"]) == 0
    assert _json(capsys)["gamma"] == 1.81


@pytest.mark.parametrize("option, named", [
    ("model.gama=1.81", "[model] gama"),                       # unknown key
    ("modle.gamma=1.81", "[modle]"),                           # unknown section
    ('model.gamma="abc"', "[model] gamma must be a finite number"),   # valid TOML, bad value
    ("model.gamma=-1", "[model] gamma must be a finite number >= 0"),
    ("model.gamma=abc", "[model] gamma must be a finite number"),   # a word, not a number
    ("model.gamma=a b", "--set model.gamma=a b"),               # not a TOML value nor a word
    ("model.gamma=1 2", "--set model.gamma=1 2"),
    ("model.gamma=1\ngamma = 2", "not a TOML value"),            # one value, not a document
    ("gamma=1.81", "SECTION.KEY=VALUE"),                         # no section
    ("model.gamma", "SECTION.KEY=VALUE"),                        # no value
    ("model.refine.h=1", "SECTION.KEY=VALUE"),                   # one level only
])
def test_bad_set_exits_2_naming_the_key(tmp_path, case_file, capsys, option, named):
    folder = tmp_path / "run"
    assert main(["run", str(case_file), "-o", str(folder), "-q", "--set", option]) == 2
    out, err = capsys.readouterr()
    assert named in err and "Traceback" not in err and out == ""
    assert not folder.exists()  # refused before anything is written
    assert main(["theory", str(case_file), "--set", option]) == 2
    assert named in capsys.readouterr().err


def test_a_bare_word_is_a_string(tmp_path, case_file, capsys):
    """--set initial.psi=noise needs no TOML quotes; it is the same as '"noise"'."""
    folder = tmp_path / "run"
    assert main(["run", str(case_file), "-o", str(folder), "-q", "--set", "initial.psi=flat",
                 "--set", "time.scheme=sbdf1", "--set", f"output.folder={tmp_path}/x"]) == 0
    case = load_case(folder / "case.toml")
    assert (case.initial.psi, case.time.scheme) == ("flat", "sbdf1")
    assert main(["theory", str(case_file), "--set", "initial.psi=noise", "--set",
                 'initial.psi="noise"']) == 0
    assert main(["theory", str(case_file), "--set", "initial.psi=nosie"]) == 2
    assert "[initial] psi" in capsys.readouterr().err


def test_text_that_is_neither_toml_nor_a_word_gets_the_quoting_hint(case_file, capsys):
    assert main(["theory", str(case_file), "--set", "initial.psi=no ise"]) == 2
    assert """--set initial.psi='"no ise"'""" in capsys.readouterr().err


# ----------------------------------------------------------------------------- theory


def test_theory_json_on_a_run_folder(runs, capsys):
    """The run made with --set model.gamma=1.9: theory reads that gamma from its case.toml.
    The numbers are checked against the closed forms of docs/model.md (exact to rounding:
    1e-12 relative)."""
    _, run_b = runs
    assert main(["theory", str(run_b), "--json"]) == 0
    data = _json(capsys)
    g, w, b, mu = 1.9, 1.0, 2.0, 0.527
    k_c2 = (w * b - 1 - mu) / (1 + b**2)
    gamma_c = (w + b * (1 + mu)) / math.sqrt(1 + b**2)
    assert data["case"] == str(run_b / "case.toml")
    assert data["model"]["gamma"] == data["gamma"] == g
    assert data["branch"] == "finite-k"
    assert data["k_c"] == pytest.approx(math.sqrt(k_c2), rel=1e-12)
    assert data["gamma_c"] == pytest.approx(gamma_c, rel=1e-12)
    assert data["epsilon"] == pytest.approx(gamma_c * (g - gamma_c) / (1 + mu + k_c2),
                                            rel=1e-12)
    assert data["wavelength"] == pytest.approx(2 * math.pi / math.sqrt(k_c2), rel=1e-12)


def test_theory_json_has_no_infinity(tmp_path, capsys):
    """k_c = 0 (omega b < 1 + mu) makes the wavelength infinite: null in strict JSON."""
    case = write_case(tmp_path / "uniform.toml")
    assert main(["theory", str(case), "--json", "--set", "model.b=0.5"]) == 0
    data = _json(capsys)
    assert data["branch"] == "uniform" and data["k_c"] == 0 and data["wavelength"] is None
    assert data["gamma_c"] == pytest.approx(math.hypot(1.527, 1.0), rel=1e-12)


def test_theory_text_on_a_run_folder_and_a_plain_folder(runs, tmp_path, capsys):
    run_a, _ = runs
    assert main(["theory", str(run_a)]) == 0
    assert re.search(r"^\s+gamma: 1\.8$", capsys.readouterr().out, re.M)
    assert main(["theory", str(tmp_path)]) == 2
    assert "not a run folder" in capsys.readouterr().err


# ----------------------------------------------------------------------------- oscillon


def test_oscillon_json(tmp_path, capsys):
    """Only JSON on stdout, with the Fig. 2 numbers. Tolerances: |psi(0)| converges to
    0.541413466 and m to -24.1168507 (docs/oscillons.md); at R = 30 the disk shifts them by
    6.6e-5 and 0.022, at h = 0.5 (P2) by < 1e-6, hence 2e-4 and 0.05. The predicted tail
    exponent is the closed form p^2 = -k_c^2 + i sqrt((gamma_c^2 - gamma^2)/(1 + b^2)),
    exact to rounding; the measured one fits a window of 15 units, 5e-3 (observed 3e-4)."""
    out = tmp_path / "o.png"
    assert main(["oscillon", "--R", "30", "--h", "0.5", "--json", "-o", str(out)]) == 0
    data = _json(capsys)
    assert data["model"] == {"gamma": 1.8, "mu": 0.527, "b": 2.0, "omega": 1.0,
                             "alpha": 1.0, "eta": 2.78}
    assert data["psi0"] == pytest.approx(0.541413466, abs=2e-4)
    assert data["mass_deficit"] == pytest.approx(-24.1168507, abs=0.05)
    assert data["rho0"] == 0.527 and data["mode"] == "far-field"
    assert data["residual"] < 1e-10
    k_c2 = (2.0 - 1.527) / 5
    gamma_c2 = (1 + 2 * 1.527) ** 2 / 5
    p = -complex(-k_c2 + 1j * math.sqrt((gamma_c2 - 1.8**2) / 5)) ** 0.5
    pred = complex(data["tail"]["p_predicted"]["re"], data["tail"]["p_predicted"]["im"])
    assert abs(pred - complex(p.real, abs(p.imag))) < 1e-12
    measured = complex(data["tail"]["p"]["re"], data["tail"]["p"]["im"])
    assert abs(measured - pred) < 5e-3
    assert data["largest_eigenvalue"]["re"] < 0 and data["stable"] is True
    assert data["figure"] == str(out) and out.stat().st_size > 10_000


def test_oscillon_pairs_json(tmp_path, capsys):
    """The pair law's numbers: the phases share their rest distances with the stability
    swapped, and alternate bound and unstable; the first opposite bound distance at R = 40,
    h = 0.2 is within 0.05 of the converged 14.09 (R = 60 to 120 and h = 0.05 move it by
    < 0.01, tests/test_oscillon_interaction.py; the coarse disk by 0.01)."""
    out = tmp_path / "pairs.png"
    assert main(["oscillon-pairs", "--R", "40", "--h", "0.2", "--json", "-o", str(out)]) == 0
    data = _json(capsys)
    rest = data["rest_distances"]
    opposite = [(r["d"], r["bound"]) for r in rest["opposite"]]
    assert [d for d, _ in opposite] == pytest.approx([r["d"] for r in rest["like"]])
    assert [b for _, b in opposite] == [not r["bound"] for r in rest["like"]]
    assert [b for _, b in opposite] == [i % 2 == 0 for i in range(len(opposite))]
    assert opposite[0][0] == pytest.approx(14.09, abs=0.05)
    assert data["figure"] == str(out) and out.stat().st_size > 10_000


def test_oscillon_pairs_runs_a_pair_and_never_overwrites_its_data(tmp_path, capsys):
    """--run measures a pair in 2D (like, 34 apart, t = 320: one velocity window after the
    transient; 15 s) into a new --write file, whose velocity has the law's sign (the law
    gives +1.41e-4 there; tests/test_oscillon_pairs.py checks the size); the same --write
    again is refused (exit 2) before anything runs and leaves the file as it was; bad
    --run values and a missing --write are exit 2."""
    data = tmp_path / "pairs.json"
    args = ["oscillon-pairs", "--R", "40", "--h", "0.2", "-o", str(tmp_path / "p.png"),
            "--run", "like:34", "--t-end", "320", "--write", str(data)]
    assert main(args) == 0
    track = json.loads(data.read_text())["tracks"][0]
    assert track["phase"] == "like" and track["velocity"]["fit"]["ddot"][0] > 0
    before = data.read_bytes()
    capsys.readouterr()
    assert main(args) == 2 and "exists" in capsys.readouterr().err
    assert data.read_bytes() == before
    for bad in (["--run", "same:3", "--write", "x.json"], ["--run", "like:-1,2"],
                ["--run", "like:3"], ["--run", "like:3", "--write", "n.json", "--t-end", "9"]):
        assert main(["oscillon-pairs", *bad]) == 2, bad


def test_no_oscillon_prints_no_json_and_exits_1(capsys):
    assert main(["oscillon", "--gamma", "1.75", "--R", "30", "--h", "0.5", "--json"]) == 1
    out, err = capsys.readouterr()
    assert out == "" and "no oscillon found" in err


# ----------------------------------------------------------------------------- figures/


def test_figure_commands_write_into_figures(tmp_path, monkeypatch, capsys):
    """Nothing lands loose in the current folder: the default is figures/, a folder given
    as -o gets the default name, a file given as -o is used (its folder made)."""
    coarse = amplitude.phase_diagram

    def phase_diagram(**kw):  # the 300 x 300 grid takes 18 s of CPU; 30 x 30 draws the same
        return coarse(**kw, n=30)

    monkeypatch.setattr(amplitude, "phase_diagram", phase_diagram)
    monkeypatch.chdir(tmp_path)
    assert main(["oscillon", "--R", "30", "--h", "0.5"]) == 0
    assert main(["phase-diagram", "--no-oscillons"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["figures"]
    assert sorted(p.name for p in (tmp_path / "figures").iterdir()) == ["fig1.png", "fig2.png"]
    assert main(["phase-diagram", "--no-oscillons", "--kappa", "0.5"]) == 0
    assert (tmp_path / "figures" / "fig1_kappa0.5.png").is_file()  # Fig. 1 kept
    assert main(["phase-diagram", "--no-oscillons", "--kappa", "0"]) == 2
    assert main(["phase-diagram", "--no-oscillons", "-o", "mine"]) == 0
    assert main(["oscillon", "--R", "30", "--h", "0.5", "-o", "deep/er/o.png"]) == 0
    assert (tmp_path / "mine" / "fig1.png").is_file()
    assert (tmp_path / "deep" / "er" / "o.png").is_file()
    lines = capsys.readouterr().out.splitlines()
    assert "figures/fig2.png" in lines and "figures/fig1.png" in lines


def test_oscillon_failure_creates_no_figures_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["oscillon", "--gamma", "1.75", "--R", "30", "--h", "0.5"]) == 1
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- frames


def test_select_frames_slices():
    """A:B[:STEP] is Python's slice of range(n), ends checked against the run."""
    for text in ("2:8:3", "::4", "-3:", ":", "1:", ":5", "::-1", "8:2:-2", "-10:-1", "0:10",
                 "0:11", "-11:", "0:99:50"):          # out-of-range ends clamp as in Python
        parts = [int(x) if x else None for x in text.split(":")]
        assert select_frames(10, text) == list(range(10))[slice(*parts)], text
    assert select_frames(10, " 2 : 8 : 3 ") == [2, 5]
    assert select_frames(1, "0:1") == [0]


@pytest.mark.parametrize("bad, message", [
    ("1:2:3:4", "A:B or A:B:STEP"), ("a:b", "whole numbers"), ("1.5:3", "whole numbers"),
    ("0:4:0", "STEP must not be 0"), ("11:", "selects none"), ("-20:-11", "selects none"),
    ("5:5", "selects none of the run's 10 frames"), ("9:2", "selects none"),
    ("every", "A:B[:STEP]"),
])
def test_select_frames_refuses(bad, message):
    with pytest.raises(FrameSelectionError, match=re.escape(message)):
        select_frames(10, bad)


def test_select_frames_counts_in_the_singular():
    with pytest.raises(FrameSelectionError, match="the run has 1 frame, numbered 0..0"):
        select_frames(1, 1)


@needs_render
def test_movie_frames_slice(runs, tmp_path, capsys):
    import imageio.v3 as iio

    run_a, _ = runs
    gif = tmp_path / "m.gif"
    assert main(["movie", str(run_a), "--frames", "0:5:2", "-o", str(gif), "--size", "64",
                 "-q"]) == 0
    assert len(iio.imread(gif, index=None)) == 3  # frames 0, 2, 4 of the 5
    # slices clamp as Python's do: 0:9 of 5 frames is all 5; one that selects none is refused
    assert main(["movie", str(run_a), "--frames", "0:9", "-o", str(gif), "--size", "64",
                 "-q"]) == 0
    assert len(iio.imread(gif, index=None)) == 5
    assert main(["movie", str(run_a), "--frames", "7:9", "-o", str(gif), "-q"]) == 2
    assert "selects none of the run's 5 frames" in capsys.readouterr().err


@needs_render
@pytest.mark.skipif(sys.platform != "linux", reason="EGL/OSMesa selection is for Linux")
def test_render_without_any_headless_library_is_one_paragraph(runs, monkeypatch, capsys):
    """No display, no EGL, no OSMesa: exit 2 naming what to install, not a traceback."""
    from fem_granular import render as R

    monkeypatch.setattr(R, "_find_library", lambda name: None)
    for var in ("DISPLAY", "WAYLAND_DISPLAY", R.VTK_WINDOW_ENV):
        monkeypatch.delenv(var, raising=False)
    assert main(["render", str(runs[0]), "-o", str(runs[0] / "x.png")]) == 2
    err = capsys.readouterr().err
    assert "cannot render" in err and "libosmesa6" in err and "Traceback" not in err
    assert not (runs[0] / "x.png").exists()


# ----------------------------------------------------------------------------- montage


@needs_render
def test_montage_defaults_beside_the_first_run(runs, capsys):
    run_a, run_b = runs
    assert main(["montage", str(run_a), str(run_b), "--size", "64"]) == 0
    assert main(["montage", str(run_b), str(run_a), "--size", "64", "--field", "rho"]) == 0
    assert capsys.readouterr().out.splitlines() == [
        str(run_a / "images" / "montage_re_psi.png"), str(run_b / "images" / "montage_rho.png")]
    assert (run_a / "images" / "montage_re_psi.png").stat().st_size > 1000
    assert [p.name for p in (run_b / "images").iterdir()] == ["montage_rho.png"]


def test_montage_takes_frames_as_render_and_movie_do(runs, tmp_path, capsys):
    """--frames (as render and movie spell it) or --frame picks the one frame of each run; a
    selection of several frames is refused with one paragraph (it was an unpacking
    traceback), before anything is drawn."""
    run_a, run_b = runs
    for option, frame in (("--frames", "first"), ("--frame", "-1"), ("--frames", "2")):
        out = tmp_path / f"m{frame}.png"
        assert main(["montage", str(run_a), str(run_b), "--size", "64", "-o", str(out),
                     option, frame]) == 0
        assert out.stat().st_size > 1000
    capsys.readouterr()
    for bad in ("all", "0:3", "2x"):
        assert main(["montage", str(run_a), "--frames", bad, "-o", str(tmp_path / "x.png")]) == 2
        err = capsys.readouterr().err
        assert "one frame of each run" in err and "Traceback" not in err
        assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.png").exists()


# ----------------------------------------------------------------------------- help, numbers


def test_top_level_help(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["--help"])
    assert stop.value.code == 0
    out = capsys.readouterr().out
    assert DESCRIPTION in out and "\n".join(EPILOG.splitlines()[:3]) in out  # not re-wrapped
    assert "\n" not in DESCRIPTION and len(DESCRIPTION) < 80
    assert "examples:" in out and "exit codes:" in out


def test_every_example_of_the_help_parses():
    examples = [line.split("   ")[0].strip() for line in EPILOG.splitlines()
                if line.startswith("  fem-granular ")]
    assert len(examples) >= 5
    for line in examples:
        args = parser().parse_args(shlex.split(line)[1:])
        assert callable(args.func), line


def test_exit_codes_are_documented_in_the_module_and_the_readme():
    import fem_granular.cli as cli

    readme = (Path(__file__).parents[1] / "README.md").read_text()
    section = readme[readme.index("Exit codes"):][:1500]
    for code in (0, 1, 2, 3, 4, 130, 143):
        assert re.search(rf"\b{code} ", cli.__doc__), code
        assert re.search(rf"\b{code} ", section), code
    assert "not converged" in cli.__doc__ and "not converged" in section


def test_counts_agree_in_number(tmp_path, capsys):
    """count, and the run and analyze reports of a one-step run holding one oscillon."""
    assert [count(n, "frame") for n in (0, 1, 2)] == ["0 frames", "1 frame", "2 frames"]
    case = write_case(tmp_path / "one.toml", radius=15.0, t_end=0.5,
                      initial='psi = "oscillons"\noscillons = [{x = 0.0, y = 0.0}]')
    folder = tmp_path / "run"
    assert main(["run", str(case), "-o", str(folder), "-q"]) == 0
    assert " after 1 step in " in capsys.readouterr().out
    assert main(["analyze", str(folder), "--frame", "last"]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert ", 1 oscillon, " in first and first.endswith("; 1 frame")
