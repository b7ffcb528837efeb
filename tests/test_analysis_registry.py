"""The registry of measures (fem_granular.analysis.registry), the frozen result, the live
tracker, and the sub-node pair distance.

* Same outputs as before the registry: the result of ``analyze_frame`` on fixture frames
  (a Fig. 4a-like pair and a 1 + 3 triangle of Gaussians, hexagons, rolls) against the
  single-module analysis of the last commit before it, read from git: every key and value
  equal, but the neighbour distances, now measured between the refined positions (within
  2h of the nodal ones: each node is within h of its peak).
* One registration adds a measure everywhere: a toy measure shows in ``row()``,
  ``columns()``, ``to_json()``, ``analysis.csv``/``.json``, the study's ``results.csv``
  and the line ``fem-granular analyze`` prints.
* The tracker's rows during ``fem_granular.run`` equal ``analyze_frame`` on the saved
  frames, exactly (the frames keep the fields' float64 bits).
* The distance of two Gaussians placed off the nodes, to h/10 (see the test).

About 30 s on 2 cores at load 16 (most of it meshing the two squares once).
"""

from __future__ import annotations

import copy
import csv
import importlib.util
import json
import math
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import test_analysis
from test_analysis import CELL, FIG2, Frame, K

import fem_granular as fg
from fem_granular import analysis as A
from fem_granular import parallel
from fem_granular.cli import main
from fem_granular.runfolder import open_run
from fem_granular.shapes import ContainerSpec
from fem_granular.study import Study, parse_study, plan
from fem_granular.theory import threshold, unstable_phase

ROOT = Path(__file__).resolve().parents[1]
#: The last commit whose analysis was one module, before the registry.
BEFORE = "cbcec395a67c35611d4f8db1c8b44e52a91f04c6"
#: Keys that now come from the refined positions (compared to 2h, not exactly).
NEIGHBOUR_KEYS = ("mean_nn_distance", "min_nn_distance")

square = test_analysis.square
PHI = unstable_phase(threshold(FIG2).k_c, FIG2)


@pytest.fixture(scope="module")
def before():
    """The analysis module as it was at BEFORE, imported from git beside the package."""
    try:
        source = subprocess.run(["git", "-C", str(ROOT), "show",
                                 f"{BEFORE}:fem_granular/analysis.py"],
                                capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("needs the repository's git history (the analysis before the registry)")
    name = "fem_granular._analysis_before"
    module = importlib.util.module_from_spec(importlib.util.spec_from_loader(name, None))
    module.__package__ = "fem_granular"
    sys.modules[name] = module          # dataclasses look their module up
    try:
        exec(compile(source, f"{BEFORE[:8]}:fem_granular/analysis.py", "exec"), module.__dict__)
    except ImportError as err:
        pytest.skip(f"the analysis before the registry no longer imports here: {err}")
    finally:
        del sys.modules[name]
    return module


@pytest.fixture(scope="module")
def box() -> Frame:
    """The paper's 40 x 40 square at h = 0.5 (Fig. 4a, b)."""
    return Frame(ContainerSpec("rectangle", lx=40.0, ly=40.0), 0.5)


def _fixtures(box: Frame, square: Frame):
    """(frame, psi, params) of a +- pair 11.3 apart, a 1 + 3 triangle, hexagons, rolls."""
    pair = (box.bump(-5.3, 0.37, np.exp(1j * PHI), 4.0)
            - box.bump(6.0, 0.37, np.exp(1j * PHI), 4.0))
    triangle = box.bump(0.2, -0.1, np.exp(1j * PHI), 4.0) - sum(
        box.bump(14 * math.cos(math.radians(a)), 14 * math.sin(math.radians(a)),
                 np.exp(1j * PHI), 4.0) for a in (90.0, 210.0, 330.0))
    hexagons = sum(np.cos(K * square.along(10.0 + a)) for a in (0.0, 120.0, 240.0))
    rolls = np.cos(K * square.along(30.0))
    return [(box, pair, FIG2), (box, triangle, FIG2), (square, hexagons, CELL),
            (square, rolls, CELL)]


def _split_neighbours(result: dict) -> tuple[dict, dict]:
    """The result without its neighbour distances, and those distances."""
    out = json.loads(json.dumps(result))
    osc = out["oscillons"]
    near = {k: osc.pop(k) for k in NEIGHBOUR_KEYS}
    near["items"] = [o.pop("nn_distance") for o in osc["items"]]
    return out, near


def test_outputs_equal_the_analysis_before_the_registry(before, box, square):
    """Every key and value of the JSON result and of the CSV row as the old code computes
    them on the same frames; the neighbour distances within 2h of the old nodal ones."""
    for frame, psi, params in _fixtures(box, square):
        args = (frame.points, frame.triangles, np.asarray(psi, dtype=complex),
                np.full(len(frame.x), params.mu), frame.container, params)
        new = A.analyze_frame(*args, sampler=frame.sampler)
        old = before.analyze_frame(*args)
        (new_json, new_near), (old_json, old_near) = map(_split_neighbours,
                                                         (new.to_json(), old))
        assert new_json == old_json
        old_row = {"classification": old["classification"], **before._row(old)}
        assert new.columns() == tuple(old_row) == A.ROW_KEYS[2:-1]
        for key, value in new.row().items():
            if key in NEIGHBOUR_KEYS:
                assert (value is None) == (old_row[key] is None)
                if value is not None:
                    assert value == pytest.approx(old_row[key], abs=2 * frame.h)
            else:
                assert value == old_row[key], key
        for key in (*NEIGHBOUR_KEYS, "items"):
            assert np.allclose(np.array(new_near[key], dtype=float),
                               np.array(old_near[key], dtype=float), atol=2 * frame.h), key


def test_the_result_is_frozen(square):
    r = square.analyze(np.cos(K * square.along(30.0)), CELL)
    for change in (lambda: r.__setitem__("classification", "x"),
                   lambda: r["oscillons"].update(count=3), lambda: r.pop("mass"),
                   lambda: r["spectrum"]["k"].append(1.0)):
        with pytest.raises((TypeError, AttributeError)):
            change()
    plain = r.to_json()
    plain["classification"] = "changed"          # a copy: the result stays as it was
    assert r["classification"] == "rolls" and type(plain["spectrum"]["k"]) is list
    assert json.loads(json.dumps(r)) == json.loads(json.dumps(r.to_json()))
    for back in (pickle.loads(pickle.dumps(r)), copy.deepcopy(r)):
        assert back == r and back.row() == r.row() and back.text() == r.text()


def test_registering_twice_is_refused(box):
    (first, *_) = A.measures()
    with pytest.raises(ValueError, match="registered already"):
        A.register(first)
    with pytest.raises(ValueError, match="taken"):
        A.register(A.Measure("other", {"mass": "mass"}, lambda frame, so_far: {}))
    clash = A.Measure("clash", {}, lambda frame, so_far: {"mass": 1.0})
    A.register(clash)
    try:
        with pytest.raises(ValueError, match="two measures write the result's mass"):
            box.analyze(np.zeros(len(box.x)), FIG2)
    finally:
        A.unregister("clash")
    assert "clash" not in {m.name for m in A.measures()}


# ----------------------------------------------------------------------------- a run


CASE = test_analysis.SHORT_RUN


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    """A 4-step run of a seeded oscillon with the analysis tracker: (folder, tracker)."""
    folder = tmp_path_factory.mktemp("tracked") / "run"
    live = A.AnalysisTracker(CASE)
    fg.run(CASE, folder=folder, trackers=[live])
    return folder, live


def _saved_rows(folder: Path) -> list[dict]:
    """``t`` and the row of analyze_frame on each saved frame of a run folder (at the
    case's element order: its max|psi| is the finite-element peak at orders 2-4)."""
    run = open_run(folder)
    case = run.case()
    return [{"t": fr.t, **A.analyze_frame(fr.points, fr.triangles, fr.psi, fr.rho,
                                          case.container, case.model,
                                          order=case.mesh.order).row()}
            for fr in run.frames()]


def test_tracker_rows_equal_the_saved_frames_analysis(tracked):
    folder, live = tracked
    saved = _saved_rows(folder)
    assert len(saved) == 5 and live.rows() == saved
    assert [t for t, _ in live.results] == [0.0, 0.5, 1.0, 1.5, 2.0]


def test_tracker_at_order_2_uses_the_element_lattice(tmp_path):
    """At [mesh] order 2 the states live on the P2 lattice, the frames' mesh: the tracker
    makes it from the case (4 s)."""
    case = {**CASE, "mesh": {"h": 1.5, "order": 2}}
    live = A.AnalysisTracker(case)
    fg.run(case, folder=tmp_path / "run", trackers=[live])
    assert live.rows() == _saved_rows(tmp_path / "run")
    assert len(live.results[0][1]["oscillons"]["items"]) == 1
    assert live.results[0][1]["n_nodes"] == len(open_run(tmp_path / "run").frame(0).points)


def _toy(frame: A.FrameData, so_far) -> dict:
    """A toy measure: twice max|psi| and the node count, from the frame and the result."""
    return {"toy": {"twice_max": 2 * float(frame.abs_psi.max()),
                    "nodes": so_far["n_nodes"]}}


TOY = A.Measure("toy", {"toy_twice_max": "toy.twice_max",
                        "toy_nodes": lambda r: r["toy"]["nodes"]},
                _toy, lambda r: f"toy = {r['toy']['twice_max']:.6g}")


@pytest.fixture
def toy():
    A.register(TOY)
    try:
        yield TOY
    finally:
        A.unregister(TOY.name)


def test_one_registration_adds_a_measure_everywhere(toy, tracked, tmp_path, capsys):
    folder, _ = tracked
    fr = open_run(folder).frame(4)
    r = A.analyze_frame(fr.points, fr.triangles, fr.psi, fr.rho,
                        ContainerSpec("disk", radius=15.0), FIG2)
    twice = 2 * float(np.abs(fr.psi).max())
    assert r.columns()[-2:] == ("toy_twice_max", "toy_nodes")
    assert r.row()["toy_twice_max"] == twice and r.row()["toy_nodes"] == len(fr.points)
    assert r.to_json()["toy"] == {"twice_max": twice, "nodes": len(fr.points)}
    assert A.ROW_KEYS[-3:] == ("toy_twice_max", "toy_nodes", "mass_drift")
    # the CLI: its line and both files
    assert main(["analyze", str(folder), "--frame", "last"]) == 0
    assert f"toy = {twice:.6g}" in capsys.readouterr().out
    assert json.loads((folder / "analysis.json").read_text())["toy"]["twice_max"] == twice
    with (folder / "analysis.csv").open() as fh:
        (row,) = csv.DictReader(fh)
    assert float(row["toy_twice_max"]) == twice
    # a study's results table: a run's row (a task's, run here without Dask) and the header
    study = _study(tmp_path / "study")
    assert {"toy_twice_max", "toy_nodes"} <= set(parallel.columns(study))
    assert "toy_twice_max" in parallel.RESULT_COLUMNS
    (planned,) = plan(study)
    planned.folder.mkdir(parents=True)
    task_row = parallel.run_one(planned.case_toml, planned.run_id, planned.folder)
    assert task_row["status"] == "completed" and task_row["toy_nodes"] > 0
    table = parallel._write_csv(study, [parallel._row(planned, "disk", task_row)])
    with table.open() as fh:
        (line,) = csv.DictReader(fh)
    assert float(line["toy_twice_max"]) == task_row["toy_twice_max"]


def _study(folder: Path) -> Study:
    """A study of one run: the short run's model, noise on a disk of radius 8 at h = 1.5."""
    base = {"model": CASE["model"], "initial": {"psi": "noise", "amplitude": 0.1, "seed": 3},
            "mesh": {"h": 1.5},
            "time": {"dt": 0.5, "t_end": 1.0}, "output": {"save_every": 0.5}}
    return parse_study({"study": {"folder": str(folder)}, "base": base,
                        "container": [{"shape": "disk", "radius": 8.0}],
                        "grid": {"model": {"gamma": [1.8]}}})


#: The columns of a study's results.csv before the registry, after its parameters.
STUDY_COLUMNS_BEFORE = (
    "area", "n_nodes", "status", "classification", "n_oscillons", "n_positive", "n_negative",
    "mean_nn_distance", "max_coordination", "k_star", "k_ratio", "patterned_fraction",
    "max_abs_psi", "mass_drift", "t", "steps", "wall_time", "worker", "error", "folder")


def test_the_registry_holds_the_builtin_columns_once():
    """The study table keeps every column it had (now with every analysis column)."""
    assert A.analysis_columns()[0] == "classification"
    assert len(set(A.analysis_columns())) == len(A.analysis_columns())
    assert set(STUDY_COLUMNS_BEFORE) <= set(parallel.result_columns())
    assert parallel.result_columns()[:3] == STUDY_COLUMNS_BEFORE[:3]
    assert parallel.result_columns()[-7:] == STUDY_COLUMNS_BEFORE[-7:]


# ----------------------------------------------------------------------------- pair distance


def test_pair_distance_is_sub_node(box):
    """Fig. 4a's geometry: a +- pair of Gaussians (width w = 4) 11.3 apart, at four random
    places and angles off the nodes of the 40 x 40 square (h = 0.5). A node is up to a
    circumradius (about h/sqrt(3) = 0.29) from its peak, so the nodal distance errs by up to
    0.58 (0.40 measured here); the refined positions, vertices of paraboloids fitted over
    rho = 2.04, are biased by the quartic term, a fraction of order (rho/w)^2 = 0.26 of
    the node's offset, less where the two offsets cancel (measured at most 0.023 over eight
    placements). The tolerance h/10 = 0.05 scales with the mesh as that bias does. The other
    Gaussian's tail moves each maximum by 4e-3 (its slope over the peak's curvature)."""
    d = 11.3
    tol = box.h / 10
    rng = np.random.default_rng(1)
    nodal_errors = []
    for _ in range(4):
        (cx, cy), angle = rng.uniform(-1, 1, 2), rng.uniform(0, np.pi)
        ux, uy = d / 2 * math.cos(angle), d / 2 * math.sin(angle)
        psi = (box.bump(cx - ux, cy - uy, np.exp(1j * PHI), 4.0)
               - box.bump(cx + ux, cy + uy, np.exp(1j * PHI), 4.0))
        osc = box.analyze(psi, FIG2)["oscillons"]
        a, b = osc["items"]
        assert osc["mean_nn_distance"] == pytest.approx(d, abs=tol)
        assert a["nn_distance"] == b["nn_distance"] == osc["min_nn_distance"]
        assert math.hypot(a["x_fit"] - b["x_fit"], a["y_fit"] - b["y_fit"]) == pytest.approx(
            osc["mean_nn_distance"], rel=1e-12)
        nodal_errors.append(abs(math.hypot(a["x"] - b["x"], a["y"] - b["y"]) - d))
    # the nodal distance of the code before fails this tolerance
    assert max(nodal_errors) > 4 * tol
