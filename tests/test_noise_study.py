"""Ensembles of noisy runs in a study: ``[study] seeds``, the streams of one seed, and the
ensemble table (mean and spread of each measure over the streams)."""

import csv
import dataclasses
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from test_study import study_toml

from fem_granular.errors import CaseError
from fem_granular.study import STREAM, Event, ensemble, load_study, plan

NOISE = "\n[base.noise]\npsi = 0.02\nseed = 4242\n"


def seeds_study(tmp_path: Path, seeds: int = 3, noise: str = NOISE,
                grid: str = "model.gamma = [1.8, 1.85]", name: str = "ens",
                event: str = "") -> Path:
    path = tmp_path / f"{name}.toml"
    text = study_toml(tmp_path / f"{name}-out", containers=[{"shape": "disk", "radius": 1.0}],
                      area=150.0, h=2.0, t_end=2.0, grid=grid,
                      extra=f"seeds = {seeds}\n{event}")
    path.write_text(text + noise)
    return path


def test_seeds_run_each_point_on_the_streams_of_the_base_seed(tmp_path):
    study = load_study(seeds_study(tmp_path, seeds=4))
    runs = plan(study)
    assert len(runs) == 8 and len({r.run_id for r in runs}) == 8
    noises = [tomllib.loads(r.case_toml)["noise"] for r in runs]
    assert {n["seed"] for n in noises} == {4242} and {n["psi"] for n in noises} == {0.02}
    assert [n["stream"] for n in noises] == [0, 1, 2, 3] * 2
    assert [r.params[STREAM] for r in runs] == [0, 1, 2, 3] * 2
    # stream i is the i-th child of SeedSequence(seed).spawn: independent, not seed + i
    child = np.random.SeedSequence(4242).spawn(4)[3]
    case_seq = np.random.SeedSequence(4242, spawn_key=(noises[3]["stream"],))
    assert (child.generate_state(4) == case_seq.generate_state(4)).all()


@pytest.mark.parametrize("extra,message", [
    ("", "[study] seeds = 3 runs an ensemble"),                      # no [noise] in the base
    ("\n[base.noise]\npsi = 0.02\n", "a [noise] seed"),             # noise without a seed
])
def test_seeds_need_a_noisy_base_with_a_seed(tmp_path, extra, message):
    with pytest.raises(CaseError, match=message.replace("[", r"\[").replace("]", r"\]")):
        load_study(seeds_study(tmp_path, noise=extra))


@pytest.mark.parametrize("seeds", ["0", "1.5", '"many"', "true"])
def test_seeds_must_be_a_whole_number_from_one(tmp_path, seeds):
    path = seeds_study(tmp_path)
    path.write_text(path.read_text().replace("seeds = 3", f"seeds = {seeds}"))
    with pytest.raises(CaseError, match=r"\[study\] seeds must be a whole number >= 1"):
        load_study(path)


def test_a_point_may_not_set_the_stream_of_a_seeds_study(tmp_path):
    with pytest.raises(CaseError, match="may not give noise.stream"):
        load_study(seeds_study(tmp_path, grid="noise.stream = [1, 2]"))


def test_a_grid_may_vary_the_noise(tmp_path):
    study = load_study(seeds_study(tmp_path, seeds=2, grid="noise.psi = [0.01, 0.03]"))
    psis = [tomllib.loads(r.case_toml)["noise"]["psi"] for r in plan(study)]
    assert psis == [0.01, 0.01, 0.03, 0.03]


def test_the_ensemble_table_has_the_mean_and_spread_over_the_streams(tmp_path):
    study = load_study(seeds_study(tmp_path, seeds=3))
    rows = []
    for k, r in enumerate(plan(study)):
        rows.append({"container": r.container, **r.params, "status": "completed",
                     "classification": "flat" if k % 3 else "localized",
                     "n_oscillons": str(k), "max_abs_psi": 0.5 + k, "k_star": ""})
    rows[-1]["status"] = "blew-up"
    table = ensemble(study, rows)
    assert [(e["model.gamma"], e["runs"], e["completed"]) for e in table] == [
        (1.8, 3, 3), (1.85, 3, 2)]
    first = table[0]
    assert first["mean_n_oscillons"] == 1.0 and first["std_n_oscillons"] == 1.0
    assert first["mean_max_abs_psi"] == 1.5 and first["mean_k_star"] is None
    assert first["classification"] == "flat: 2; localized: 1"
    assert STREAM not in first
    assert table[1]["std_max_abs_psi"] == pytest.approx(math.sqrt(0.5))    # 3.5, 4.5


def test_a_seeds_study_runs_and_writes_its_ensemble_table(tmp_path):
    """Three streams, their mean and spread, and event times: "max_abs_psi > 0" at the
    first frame of each run, and "max_abs_psi <= x" (x the median of every frame of the
    three) at the first frame of each run that reaches it, as diagnostics.csv has it."""
    pytest.importorskip("distributed")
    from fem_granular.parallel import run_study
    from fem_granular.runfolder import read_rows

    event = 'event = {column = "max_abs_psi", above = 0.0}'
    study = load_study(seeds_study(tmp_path, seeds=3, grid="model.gamma = [1.8]",
                                   event=event))
    result = run_study(study, n_workers=1, report=False)
    assert [r["status"] for r in result.rows] == ["completed"] * 3
    with open(result.ensemble, newline="") as fh:
        (row,) = list(csv.DictReader(fh))
    assert row["runs"] == row["completed"] == "3" and float(row["std_max_abs_psi"]) > 0
    assert float(row["mean_max_abs_psi"]) == pytest.approx(
        np.mean([r["max_abs_psi"] for r in result.rows]))
    assert row["events"] == "3" and float(row["mean_event_t"]) == 0.0   # the first frame
    runs = [read_rows(Path(r["folder"])) for r in result.rows]
    x = float(np.median([d["max_abs_psi"] for rows in runs for d in rows]))
    expected = [next(d["t"] for d in rows if d["max_abs_psi"] <= x) for rows in runs
                if any(d["max_abs_psi"] <= x for d in rows)]
    (again,) = ensemble(dataclasses.replace(study, event=Event("max_abs_psi", below=x)),
                        result.rows)
    assert again["events"] == len(expected) >= 1
    assert again["mean_event_t"] == pytest.approx(np.mean(expected))


@pytest.mark.parametrize("event,message", [
    ('event = {column = "max_abs_psi"}', "exactly one of above or below"),
    ('event = {column = "max_abs_psi", above = 1, below = 0}', "exactly one of"),
    ('event = {column = "colour", above = 1}', r"\[study\] event column"),
    ('event = {column = "max_abs_psi", above = 1, when = 2}', "when"),
])
def test_bad_events_name_the_field(tmp_path, event, message):
    with pytest.raises(CaseError, match=message):
        load_study(seeds_study(tmp_path, event=event))


def test_an_event_needs_seeds(tmp_path):
    path = seeds_study(tmp_path, event='event = {column = "max_abs_psi", above = 1}')
    path.write_text(path.read_text().replace("seeds = 3", ""))
    with pytest.raises(CaseError, match="needs \\[study\\] seeds"):
        load_study(path)


def test_a_study_without_seeds_is_planned_as_before(tmp_path):
    path = seeds_study(tmp_path)
    path.write_text(path.read_text().replace("seeds = 3", ""))
    study = load_study(path)
    assert study.seeds is None and [r.params for r in plan(study)] == [
        {"model.gamma": 1.8}, {"model.gamma": 1.85}]
