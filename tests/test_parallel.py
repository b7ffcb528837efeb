"""Studies on a real cluster (fem_granular.parallel, issue 13 part 8): the worker count from
dask's CPU_COUNT, a memory limit per worker, the version check on connect, one writer per
run folder across tasks, and a shared folder mounted at another path on the workers."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from test_study import write_study

from fem_granular import parallel
from fem_granular.parallel import StudyError, check_versions, read_results, run_one, run_study
from fem_granular.study import load_study, plan

distributed = pytest.importorskip("distributed")


class FakeClient:
    """What check_versions asks of a client: Dask's check, and a function on each worker."""

    def __init__(self, dask_error: str | None = None, worker: dict | None = None) -> None:
        self.dask_error, self.worker = dask_error, worker

    def get_versions(self, check: bool = False) -> dict:
        if check and self.dask_error:
            raise ValueError(self.dask_error)
        return {}

    def run(self, fn):
        here = fn()
        return {"tcp://w1:1": {**here, **(self.worker or {})}, "tcp://w2:1": here}


def test_version_check_names_the_worker_and_the_package():
    check_versions(FakeClient())                       # the same versions: accepted
    with pytest.raises(StudyError, match="tcp://w1:1: numpy 0.1"):
        check_versions(FakeClient(worker={"numpy": "0.1"}))
    with pytest.raises(StudyError, match="fem-granular missing"):
        check_versions(FakeClient(worker={"fem-granular": "missing"}))
    with pytest.raises(StudyError, match="msgpack"):
        check_versions(FakeClient(dask_error="Mismatched versions found: msgpack"))


def test_version_check_on_a_real_cluster():
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=":0") as cluster, \
            distributed.Client(cluster) as client:
        check_versions(client)                         # the same environment: accepted


def test_local_cluster_uses_cpu_count_and_the_memory_limit(monkeypatch):
    import dask.system

    made = {}

    class Cluster:
        def __init__(self, **kw):
            made.update(kw)

    monkeypatch.setattr(dask.system, "CPU_COUNT", 3)
    monkeypatch.setattr(distributed, "LocalCluster", Cluster)
    monkeypatch.setattr(distributed, "Client", lambda cluster: ("client", cluster))
    parallel._connect(None, None, "1.5GB", lambda _: None)
    assert made["n_workers"] == 3 and made["memory_limit"] == "1.5GB"
    assert made["threads_per_worker"] == 1
    parallel._connect(None, 1, None, lambda _: None)
    assert made["n_workers"] == 1 and made["memory_limit"] == "auto"


def test_a_task_never_writes_a_folder_another_process_holds(tmp_path):
    """A cancelled task still running elsewhere keeps its folder: the resubmission is
    recorded as failed, naming the holder, and writes nothing there."""
    study = load_study(write_study(tmp_path, containers=[{"shape": "disk", "radius": 1.0}],
                                   grid="model.gamma = [1.8]"))
    planned = plan(study)[0]
    planned.folder.mkdir(parents=True)
    holder = subprocess.Popen([sys.executable, "-c", (
        "import time; from fem_granular.runfolder import RunLock; "
        f"RunLock({str(planned.folder)!r}); print('locked', flush=True); time.sleep(120)")],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        row = run_one(planned.case_toml, planned.run_id, planned.folder)
        assert row["status"] == "failed" and f"pid {holder.pid}" in row["error"]
        assert sorted(p.name for p in planned.folder.iterdir()) == [".lock"]
    finally:
        holder.kill()
        holder.wait()
    assert run_one(planned.case_toml, planned.run_id, planned.folder)["status"] == "completed"


def test_workers_may_see_the_shared_folder_at_another_path(tmp_path):
    """The workers get each run's folder below --worker-folder (here a second path to the
    same folder, as a cluster's mount would be); the table names the client's paths."""
    path = write_study(tmp_path, containers=[{"shape": "disk", "radius": 1.0}])
    study = load_study(path)
    study.folder.mkdir(parents=True)
    mount = tmp_path / "mnt"
    mount.symlink_to(study.folder)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=":0") as cluster, \
            distributed.Client(cluster) as client:
        result = run_study(study, client=client, worker_folder=mount, report=False,
                           resume=True)
    rows = read_results(study.folder)
    assert [r["status"] for r in rows] == ["completed", "completed"]
    for row in result.rows:
        assert Path(row["folder"]).parent.parent == study.folder      # the client's path
        assert (Path(row["folder"]) / "result.json").is_file()
        assert str(mount) in (Path(row["folder"]) / "run.log").read_text()


SQUARE_GEO = ("Point(1) = {0, 0, 0};\nPoint(2) = {20, 0, 0};\nPoint(3) = {20, 20, 0};\n"
              "Point(4) = {0, 20, 0};\nLine(1) = {1, 2};\nLine(2) = {2, 3};\n"
              "Line(3) = {3, 4};\nLine(4) = {4, 1};\nCurve Loop(1) = {1, 2, 3, 4};\n"
              "Plane Surface(1) = {1};\n")


def test_a_run_that_failed_before_its_folder_was_a_run_folder_is_retried(tmp_path):
    """A run whose mesh failed left result.json and error.txt but no status.json: resuming
    refused to clear that folder (not a run folder) and recorded that refusal over the
    original error. Now the retry runs, the original traceback is kept beside the folder as
    RUN.error-1.txt, and result.json records the attempt and that file."""
    geo = tmp_path / "shape.geo"
    geo.write_text("Point(1) = {0, 0, 0\n")                 # not valid Gmsh
    study = load_study(write_study(tmp_path, containers=[{"shape": "file", "path": str(geo)}],
                                   grid="model.gamma = [1.8]"))
    planned = plan(study)[0]
    first = run_one(planned.case_toml, planned.run_id, planned.folder)
    assert first["status"] == "failed" and "MeshError" in first["error"]
    assert not (planned.folder / "status.json").exists()
    original = (planned.folder / "error.txt").read_text()
    for attempt in (2, 3):                                  # a second failure keeps both
        geo.write_text("Point(1) = {0, 0, 0\n" if attempt == 2 else SQUARE_GEO)
        row = run_one(planned.case_toml, planned.run_id, planned.folder)
        assert row["attempt"] == attempt
    assert row["status"] == "completed", row
    kept = [planned.folder.with_name(f"{planned.run_id}.error-{n}.txt") for n in (1, 2)]
    assert kept[0].read_text() == original and "MeshError" in kept[1].read_text()
    assert row["earlier_errors"] == ", ".join(p.name for p in kept)
    assert parallel.read_result(planned.folder / "result.json")["attempt"] == 3
