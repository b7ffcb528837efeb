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
