"""Shared fixtures: a private mesh cache, and the Fig. 2 parameters as a case dictionary."""

import copy
import signal

import pytest

#: Fig. 2 of the paper: gamma_c = 1.813, k_c = 0.3076 at these values.
FIG2_MODEL = {"gamma": 1.8, "omega": 1.0, "b": 2.0, "alpha": 1.0, "eta": 2.78, "mu": 0.527}


@pytest.fixture(autouse=True, scope="session")
def _mesh_cache(tmp_path_factory):
    """Generated meshes go to a temporary cache, never into the repository."""
    mp = pytest.MonkeyPatch()
    mp.setenv("FEM_GRANULAR_MESH_CACHE", str(tmp_path_factory.mktemp("mesh-cache")))
    yield
    mp.undo()


@pytest.fixture(autouse=True)
def _default_sigint():
    """Each test starts with Python's own SIGINT handler, as a script or a notebook does.
    A suite started in the background by a non-interactive shell (``.ci/run &``) inherits
    SIGINT ignored, and so do its pytest-xdist workers until some test (the Jupyter
    kernel's) resets it, which made the test of the handler's restoration depend on the
    worker that ran it."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def make_case(container: dict, h: float, *, dt: float, t_end: float, initial: dict,
              scheme: str = "sbdf2", shift: float = 1.0, **model) -> dict:
    """A case dictionary with the Fig. 2 model, overridden by ``model``."""
    return {
        "model": {**copy.deepcopy(FIG2_MODEL), **model},
        "container": container,
        "mesh": {"h": h},
        "initial": initial,
        "time": {"scheme": scheme, "dt": dt, "t_end": t_end, "shift": shift},
        "output": {"folder": "unused", "save_every": t_end},
    }


def press_ctrl_c_at(monkeypatch, t: float) -> None:
    """Make the next run raise KeyboardInterrupt once, when its state first reaches time
    ``t`` (as Ctrl-C in a notebook would, where no signal handler is installed)."""
    from fem_granular import simulation

    real, pressed = simulation.diagnostics, []

    def interrupted(state, *args):
        if state.t >= t and not pressed:
            pressed.append(state.t)
            raise KeyboardInterrupt
        return real(state, *args)

    monkeypatch.setattr(simulation, "diagnostics", interrupted)
