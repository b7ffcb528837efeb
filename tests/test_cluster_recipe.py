"""The cluster recipe of docs/studies.md, run: its script, verbatim but for its three paths,
against a stand-in for dask-jobqueue's SLURMCluster that is a real ``distributed.LocalCluster``
(there is no SLURM here), and the version check for a client the caller brings.

The stand-in accepts only the keywords SLURMCluster has, and refuses what the review found
wrong in the old recipe: ``--cpus-per-task`` given again beside ``cores``, no ``--lifetime``
shorter than the walltime, a ``python`` that does not exist; it records that the cluster was
closed. The run itself goes through the same ``run_study(..., client=client,
worker_folder=...)`` call that a real cluster gets.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from test_study import SHAPES, write_study

from fem_granular.parallel import StudyError, package_versions, run_one, run_study
from fem_granular.study import load_study, plan

distributed = pytest.importorskip("distributed")
ROOT = Path(__file__).resolve().parents[1]

STAND_IN = '''
"""A stand-in for dask_jobqueue (tests only): SLURMCluster as a LocalCluster."""
import os
import re
from pathlib import Path

from distributed import LocalCluster

KEYWORDS = {"cores", "processes", "memory", "walltime", "python", "worker_extra_args",
            "job_extra_directives", "job_script_prologue", "account", "queue",
            "local_directory", "log_directory", "job_cpu", "job_mem", "name"}


def seconds(text):
    """'04:00:00' or '3h45m', '5m', '90s' in seconds."""
    if ":" in text:
        h, m, s = (int(x) for x in text.split(":"))
        return 3600 * h + 60 * m + s
    units = dict(h=3600, m=60, s=1)
    return sum(int(n) * units[u] for n, u in re.findall(r"(\\d+)([hms])", text))


class SLURMCluster(LocalCluster):
    def __init__(self, **kw):
        unknown = set(kw) - KEYWORDS
        if unknown:
            raise TypeError(f"SLURMCluster has no keyword {sorted(unknown)}")
        if any("cpus-per-task" in d for d in kw.get("job_extra_directives", [])):
            raise ValueError("--cpus-per-task given twice: cores sets it")
        if not os.access(kw["python"], os.X_OK):
            raise ValueError(f"no python at {kw['python']} on the nodes")
        args = kw.get("worker_extra_args", [])
        lifetime = seconds(args[args.index("--lifetime") + 1])
        stagger = seconds(args[args.index("--lifetime-stagger") + 1])
        if lifetime + stagger >= seconds(kw["walltime"]):
            raise ValueError("workers would outlive the walltime")
        self.threads = kw["cores"] // kw["processes"]
        super().__init__(n_workers=0, threads_per_worker=self.threads, processes=True,
                         host="127.0.0.1", dashboard_address=":0")

    def adapt(self, minimum_jobs, maximum_jobs):
        self.scale(min(maximum_jobs, 1))     # one local worker stands for the jobs

    def close(self, *args, **kw):
        Path(os.environ["CLOSED_MARK"]).write_text("closed")
        return super().close(*args, **kw)
'''


def recipe() -> str:
    """The Python block of the SLURM section of docs/studies.md."""
    text = (ROOT / "docs" / "studies.md").read_text()
    section = text[text.index("### On a SLURM cluster"):text.index("## Results")]
    (block,) = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    return block


def test_the_recipe_runs_on_a_local_cluster(tmp_path):
    """The documented script, its STUDY, ON_NODES and PYTHON set to this machine's: the study
    completes, the workers write through the other path, each run's provenance names the
    study and its task, and the cluster is closed."""
    study_file = write_study(tmp_path, containers=SHAPES[:1], grid="model.gamma = [1.8, 1.9]")
    out = tmp_path / "tiny-out"
    mount = tmp_path / "mounted"          # the shared folder, where the nodes see it
    out.mkdir()
    mount.symlink_to(out)
    paths = {"STUDY": study_file, "ON_NODES": mount, "PYTHON": sys.executable}
    script = recipe()
    for name, value in paths.items():
        script, n = re.subn(rf'^{name} = ".*?"', f"{name} = {str(value)!r}", script,
                            flags=re.M)
        assert n == 1, name
    (tmp_path / "recipe.py").write_text(script)
    stub = tmp_path / "stub" / "dask_jobqueue"
    stub.mkdir(parents=True)
    (stub / "__init__.py").write_text(textwrap.dedent(STAND_IN))
    mark = tmp_path / "closed"
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "stub"), "CLOSED_MARK": str(mark)}
    done = subprocess.run([sys.executable, "recipe.py"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300, env=env)
    assert done.returncode == 0, done.stderr
    assert "2 of 2 runs completed" in done.stdout
    assert mark.read_text() == "closed"
    study = load_study(study_file)
    runs = plan(study)
    for planned in runs:
        result = json.loads((planned.folder / "result.json").read_text())
        assert result["status"] == "completed"
        assert result["folder"] == str(mount / "runs" / planned.run_id)   # the nodes' path
        (session,) = json.loads((planned.folder / "provenance.json").read_text())["sessions"]
        assert session["study"]["name"] == "tiny" and session["study"]["run"] == planned.run_id
    ids = {json.loads((p.folder / "provenance.json").read_text())["sessions"][0]["study"]["id"]
           for p in runs}
    assert len(ids) == 1                  # one study, one id


@pytest.fixture(scope="module")
def client():
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=":0") as cluster, \
            distributed.Client(cluster) as c:
        yield c


# run on the worker: make fem-granular there report another numpy than the client's
PRETEND = """
import fem_granular.parallel as p
if not hasattr(p, "_real_versions"):
    p._real_versions = p.package_versions
p.package_versions = lambda: {**p._real_versions(), "numpy": "0.0"}
"""
UNDO = "import fem_granular.parallel as p\np.package_versions = p._real_versions\n"


def test_a_client_the_caller_brings_is_version_checked(tmp_path, client):
    """run_study(client=...) checks the workers as --scheduler does (it did not: the old
    SLURM recipe, which passes its own client, ran on any versions)."""
    client.run(exec, PRETEND, {})
    try:
        with pytest.raises(StudyError, match=r"numpy 0\.0 \(here "):
            run_study(load_study(write_study(tmp_path, containers=SHAPES[:1],
                                             grid="model.gamma = [1.8]")), client=client)
    finally:
        client.run(exec, UNDO, {})
    assert not (tmp_path / "tiny-out" / "runs" / "disk__model.gamma=1.8").exists()


def test_a_worker_with_other_versions_runs_nothing(tmp_path):
    """A worker that joined after the check compares its versions with the client's, sent
    with each task, and records the run as failed, naming the package, without running."""
    (planned,) = plan(load_study(write_study(tmp_path, containers=SHAPES[:1],
                                             grid="model.gamma = [1.8]")))
    client_versions = {**package_versions(), "scipy": "0.0"}
    row = run_one(planned.case_toml, planned.run_id, planned.folder, None, client_versions)
    assert row["status"] == "failed" and "scipy" in row["error"]
    assert "(client 0.0)" in row["error"]
    assert not planned.folder.exists()
    assert run_one(planned.case_toml, planned.run_id, planned.folder, None,
                   package_versions())["status"] == "completed"
