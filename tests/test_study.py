"""Studies: the study file, equal-area scaling, and runs on Dask (a real LocalCluster).

The cluster tests use real worker processes on loopback; each run is a coarse mesh and a
few steps, so that a study of six runs takes a few seconds. Fields are compared bit for
bit where the claim is determinism, since nothing but the worker differs.
"""

import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import meshio
import numpy as np
import pytest
from conftest import FIG2_MODEL

from fem_granular.cli import main
from fem_granular.errors import CaseError
from fem_granular.parallel import (
    HEAD_COLUMNS,
    StudyError,
    columns,
    read_results,
    result_columns,
    run_study,
)
from fem_granular.shapes import ContainerSpec
from fem_granular.study import (
    extent,
    load_study,
    parameters,
    parse_study,
    plan,
    scale_container,
)

distributed = pytest.importorskip("distributed")

SHAPES = [
    {"shape": "disk", "radius": 1.0},
    {"shape": "rectangle", "lx": 2.0, "ly": 1.0},
    {"shape": "ellipse", "rx": 1.0, "ry": 0.4},
    {"shape": "annulus", "r_inner": 0.3, "r_outer": 1.0},
    {"shape": "stadium", "lx": 1.0, "radius": 0.5},
    {"shape": "polygon", "vertices": [[math.cos(a), math.sin(a)]
                                      for a in np.linspace(0, 2 * math.pi, 7)[:-1]]},
]


def study_toml(folder: Path, *, containers=SHAPES[:3], area=400.0, h=2.0, t_end=5.0,
               grid='model.gamma = [1.8, 1.9]', extra="") -> str:
    """A study file: Fig. 2 model, noise seed, the given containers of equal area."""
    blocks = "\n".join(
        "[[container]]\n" + "\n".join(f"{k} = {json.dumps(v)}" for k, v in c.items())
        for c in containers)
    model = "\n".join(f"{k} = {v}" for k, v in FIG2_MODEL.items())
    return f"""
[study]
folder = "{folder}"
scale = "area"
area = {area}
{extra}

[base.model]
{model}

[base.mesh]
h = {h}

[base.initial]
psi = "noise"
amplitude = 0.1
seed = 3

[base.time]
dt = 0.5
t_end = {t_end}

[base.output]
save_every = {t_end / 2}

{blocks}

[grid]
{grid}
"""


def write_study(tmp_path: Path, name: str = "tiny", **kw) -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(study_toml(tmp_path / f"{name}-out", **kw))
    return path


def last_fields(folder: Path) -> np.ndarray:
    frames = sorted((folder / "frames").glob("*.vtu"))
    data = meshio.read(frames[-1]).point_data
    return np.column_stack([data[k] for k in ("re_psi", "im_psi", "rho")])


@pytest.fixture(scope="module")
def cluster():
    """Two single-threaded worker processes on loopback, shared by the tests below."""
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=":0") as c:
        yield c


@pytest.fixture
def client(cluster):
    with distributed.Client(cluster) as c:
        yield c


# ----------------------------------------------------------------------------- the file


@pytest.mark.parametrize("spec", SHAPES, ids=lambda s: s["shape"])
def test_equal_area_and_equal_size_scaling(tmp_path, spec):
    base = ContainerSpec(**{k: tuple(map(tuple, v)) if k == "vertices" else v
                            for k, v in spec.items()})
    # scaling multiplies every length, so the area goes with the square (to round-off)
    assert scale_container(base, 3.0).area() == pytest.approx(9 * base.area(), rel=1e-12)
    path = write_study(tmp_path, containers=[spec], area=1234.5)
    (c,) = load_study(path).containers
    assert c.spec.area() == pytest.approx(1234.5, rel=1e-12)
    path.write_text(path.read_text().replace('scale = "area"\narea = 1234.5',
                                             'scale = "size"\nsize = 50.0'))
    (c,) = load_study(path).containers
    assert extent(c.spec) == pytest.approx(50.0, rel=1e-12)


HUGE_OR_TINY = {"overflow": {"shape": "disk", "radius": 1.4e154},  # r**2: OverflowError
                "inf": {"shape": "rectangle", "lx": 1e200, "ly": 1e200},  # lx*ly = inf
                "zero": {"shape": "disk", "radius": 1e-170}}  # pi*r**2 = 0.0


@pytest.mark.parametrize("kind", HUGE_OR_TINY)
def test_a_container_whose_area_a_double_cannot_hold_is_refused(tmp_path, capsys, kind):
    """scale = "area" needs the container's area: past the range of a double (or 0 in it)
    it is refused by name, never a traceback (OverflowError, ZeroDivisionError) nor a
    container scaled to 0; ``fem-granular study`` exits 2 with one paragraph, before any
    run (the command in this process: a subprocess costs 10 s of Dask imports)."""
    path = write_study(tmp_path, containers=[SHAPES[0], HUGE_OR_TINY[kind]])
    expected = "cannot be scaled to [study] area = 400: its area is beyond the range"
    with pytest.raises(CaseError, match=re.escape(expected)):
        load_study(path)
    assert main(["study", str(path), "-q", "--no-report"]) == 2
    err = capsys.readouterr().err
    assert expected in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "tiny-out").exists()


def test_a_huge_container_is_scaled_by_its_size(tmp_path):
    # scale = "size" needs only the extent, which a double holds: no area is computed
    path = write_study(tmp_path, containers=[SHAPES[0], HUGE_OR_TINY["overflow"]])
    path.write_text(path.read_text().replace('scale = "area"\narea = 400.0',
                                             'scale = "size"\nsize = 50.0'))
    assert [extent(c.spec) for c in load_study(path).containers] == pytest.approx([50.0] * 2)


def test_plan_is_every_combination_with_its_values(tmp_path):
    path = write_study(tmp_path, grid="model.gamma = [1.8, 1.9]\nmesh.h = [2.0, 3.0]")
    runs = plan(load_study(path))
    assert len(runs) == 3 * 2 * 2 and len({r.run_id for r in runs}) == 12
    assert len({r.folder for r in runs}) == 12
    r = next(r for r in runs if r.container == "ellipse" and r.params == {
        "model.gamma": 1.9, "mesh.h": 3.0})
    assert "gamma = 1.9" in r.case_toml and "h = 3.0" in r.case_toml
    assert str(r.folder) in r.case_toml


@pytest.mark.parametrize("edit, message", [
    (('scale = "area"', 'scale = "volume"'),
     '[study] scale must be one of "area", "size", "none"; given "volume"'),
    (('scale = "area"', 'scale = "area"\nworkers = 3'), "Unknown key [study] workers"),
    (("model.gamma = [1.8, 1.9]", "model.gamma = 1.8"), "[grid] model.gamma must be a "
                                                        "non-empty list"),
    (("model.gamma = [1.8, 1.9]", "output.folder = ['a']"), "'output' is not a section a "
                                                            "study may vary"),
    (("model.gamma = [1.8, 1.9]", "model.gamma = [1.8, -1.0]"), "point model.gamma=-1"),
    (("model.gamma = [1.8, 1.9]", "mesh.h = [0.0]"), "[mesh] h"),
    (("[base.mesh]", "[base.mesh]\nsize = 3"), "[mesh]"),
    (('shape = "ellipse"', 'shape = "oval"'),
     '[[container]] #3: [container] shape = "oval" (a string) is not a known shape'),
    (("[grid]", "[[point]]\nmodel.gamma = 1.8\n[grid]"), "either [grid]"),
    (("area = 400.0", "area = -4"), "[study] area must be a finite number > 0; given -4"),
])
def test_bad_study_files_name_the_field(tmp_path, edit, message):
    path = write_study(tmp_path)
    path.write_text(path.read_text().replace(*edit, 1))
    with pytest.raises(CaseError) as err:
        load_study(path)
    assert message in str(err.value)


def test_repeated_shapes_get_numbered_labels_and_labels_must_be_unique(tmp_path):
    path = write_study(tmp_path, containers=[SHAPES[0], SHAPES[0]])
    assert [c.label for c in load_study(path).containers] == ["disk", "disk-2"]
    labelled = [{**SHAPES[0], "label": "a"}, {**SHAPES[1], "label": "a"}]
    with pytest.raises(CaseError, match="label 'a' is used twice"):
        load_study(write_study(tmp_path, name="twice", containers=labelled))


def test_base_case_file_and_point_list(tmp_path):
    data = {"study": {"base": str(Path("cases/oscillon_disk.toml").absolute()),
                      "folder": str(tmp_path / "out"), "scale": "none"},
            "container": [{"shape": "disk", "radius": 30.0}, {"shape": "rectangle",
                                                              "lx": 60.0, "ly": 40.0}],
            "point": [{"model": {"gamma": 1.79}}, {"model": {"gamma": 1.81}, "mesh": {"h": 1}}]}
    study = parse_study(data)
    assert study.base.model.gamma == 1.8 and study.containers[0].spec.radius == 30.0
    runs = plan(study)
    assert [r.point for r in runs[:2]] == ["model.gamma=1.79", "model.gamma=1.81,mesh.h=1"]
    # the parameter columns of results.csv and of the ensemble: each key once, as first met
    assert parameters(study) == ["model.gamma", "mesh.h"]
    assert columns(study) == [*HEAD_COLUMNS, "model.gamma", "mesh.h", *result_columns()]


# ----------------------------------------------------------------------------- on Dask


def test_tiny_study_on_a_scheduler_given_by_address(tmp_path, cluster, capsys):
    """3 containers x 2 gamma through the CLI's --scheduler, on a loopback cluster."""
    path = write_study(tmp_path)
    assert main(["study", str(path), "--scheduler", cluster.scheduler_address, "-q"]) == 0
    out = capsys.readouterr()
    assert "6 of 6 runs completed" in out.out and "Dask dashboard: http" in out.err
    rows = read_results(tmp_path / "tiny-out")
    assert [r["status"] for r in rows] == ["completed"] * 6
    assert {r["container"] for r in rows} == {"disk", "rectangle", "ellipse"}
    assert {r["model.gamma"] for r in rows} == {"1.8", "1.9"}
    for r in rows:
        # the discrete area of a polygonal mesh of the curved shapes lies just inside
        assert float(r["area"]) == pytest.approx(400.0, rel=0.02)
        assert abs(float(r["mass_drift"])) < 1e-12      # mass conservation, every run
    pq = pytest.importorskip("pyarrow.parquet")
    assert pq.read_table(tmp_path / "tiny-out" / "results.parquet").num_rows == 6
    out_dir = tmp_path / "tiny-out"
    assert sorted(p.name for p in (out_dir / "montages").iterdir()) == [
        "model.gamma=1.8.png", "model.gamma=1.9.png"]
    import imageio.v3 as iio

    for image in [*(out_dir / "montages").iterdir(), out_dir / "summary.png"]:
        pixels = iio.imread(image)
        assert pixels.std() > 10          # a picture, not a blank canvas


def test_fields_do_not_depend_on_the_number_of_workers(tmp_path, client):
    two = run_study(load_study(write_study(tmp_path, name="two")), client=client,
                    report=False)
    one = run_study(load_study(write_study(tmp_path, name="one")), n_workers=1,
                    report=False)
    assert len({r["worker"] for r in two.rows}) == 2           # both workers took runs
    for a, b in zip(one.rows, two.rows, strict=True):
        assert a["run"] == b["run"]
        np.testing.assert_array_equal(last_fields(Path(a["folder"])),
                                      last_fields(Path(b["folder"])))


def test_a_failed_run_is_recorded_and_the_rest_go_on(tmp_path, cluster, capsys):
    broken = tmp_path / "broken.geo"
    broken.write_text("Point(1) = {0, 0, 0\n")             # not valid Gmsh
    containers = [SHAPES[0], {"shape": "file", "path": str(broken)}]
    path = write_study(tmp_path, containers=containers, grid="model.gamma = [1.8]")
    assert main(["study", str(path), "--scheduler", cluster.scheduler_address, "-q"]) == 1
    rows = read_results(tmp_path / "tiny-out")
    assert [r["status"] for r in rows] == ["completed", "failed"]
    assert "MeshError" in rows[1]["error"] and "broken.geo" in rows[1]["error"]
    assert "file__model.gamma=1.8: failed" in capsys.readouterr().err


def test_a_killed_worker_loses_nothing(tmp_path, client):
    """SIGKILL the worker running a task: the scheduler reruns it elsewhere."""
    # about 2 s per run, so that the kill lands inside the run it is aimed at
    path = write_study(tmp_path, containers=SHAPES[:2], area=2500.0, h=0.8, t_end=300.0)
    study = load_study(path)
    box: dict = {}
    thread = threading.Thread(target=lambda: box.update(r=run_study(study, client=client,
                                                                    report=False)))
    thread.start()
    victim, running = None, []
    deadline = time.monotonic() + 60
    while victim is None and time.monotonic() < deadline:
        busy = {w: keys for w, keys in client.processing().items() if keys}
        started = list((study.folder / "runs").glob("*/diagnostics.csv"))
        if busy and started:
            victim, running = next(iter(busy.items()))
        time.sleep(0.05)
    assert victim is not None, "no run started within 60 s"
    pid = client.run(os.getpid, workers=[victim])[victim]
    os.kill(pid, signal.SIGKILL)
    thread.join(timeout=120)
    assert not thread.is_alive()
    rows = box["r"].rows
    assert [r["status"] for r in rows] == ["completed"] * 4
    killed = [r for r in rows if any(r["run"] in str(key) for key in running)]
    assert killed and all(not r["worker"].endswith(f":{pid}") for r in killed)  # redone
    for r in rows:
        assert float(r["t"]) == 300.0 and abs(float(r["mass_drift"])) < 1e-12


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)],
                         ids=["SIGINT", "SIGTERM"])
def test_resume_after_the_client_is_interrupted_reruns_only_the_missing(tmp_path, client,
                                                                        sig, code):
    # runs of about 3 s each (6k nodes, 800 steps), so that SIGINT lands between two
    # runs with seconds to spare: the signal is sent within 50 ms of the first one ending
    path = write_study(tmp_path, containers=SHAPES[:2], area=2500.0, h=0.7, t_end=400.0)
    out = tmp_path / "tiny-out"
    proc = subprocess.Popen([sys.executable, "-m", "fem_granular.cli", "study", str(path),
                             "--workers", "1", "-q", "--no-report"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not list(out.glob("runs/*/result.json")) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, "the study ended before it could be interrupted"
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err
    assert "continue with --resume" in err
    done = {p.parent.name: p.stat().st_mtime_ns for p in out.glob("runs/*/result.json")}
    assert 1 <= len(done) < 4
    study = load_study(path)
    with pytest.raises(StudyError, match="pass --resume"):
        run_study(study, client=client)
    result = run_study(study, client=client, resume=True, report=False)
    assert sorted(result.skipped) == sorted(done)
    assert [r["status"] for r in result.rows] == ["completed"] * 4
    for name, mtime in done.items():      # untouched: not run again
        assert (out / "runs" / name / "result.json").stat().st_mtime_ns == mtime


def test_resume_refuses_a_changed_study(tmp_path, client):
    path = write_study(tmp_path, containers=SHAPES[:1], grid="model.gamma = [1.8]")
    run_study(load_study(path), client=client, report=False)
    path.write_text(path.read_text().replace("amplitude = 0.1", "amplitude = 0.2"))
    with pytest.raises(StudyError, match="the study file changed"):
        run_study(load_study(path), client=client, resume=True)


@pytest.mark.parametrize("path", sorted(Path(__file__).parents[1].glob("cases/studies/*.toml")),
                         ids=lambda p: p.stem)
def test_shipped_studies_are_valid(path):
    study = load_study(path)
    runs = plan(study)
    assert len(runs) == len(study.containers) * len(study.points) >= 4
    for c in study.containers:
        if c.spec.shape != "file":
            assert c.spec.area() == pytest.approx(study.target, rel=1e-12)
