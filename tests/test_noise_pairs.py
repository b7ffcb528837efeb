"""The noisy-pair harness (fem_granular.noise_pairs): its stopping rule's pieces, the
censored rate, and two tiny real runs (a censored time at σ = 0, an event at a large σ).
The ensembles are benchmarks/noise_pairs.py's (docs/noise.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fem_granular import noise_pairs as N
from fem_granular.analysis import lumped_mass
from fem_granular.mesh_sizes import MeshOptions
from fem_granular.meshing import build_mesh
from fem_granular.shapes import ContainerSpec

#: A tiny box: walls 8 from the oscillons (their cores are 5 wide), h = 1.5; the runs
#: take a second or two.
TINY = {"h": 1.5, "margin": 8.0}


def _run(phase, sigma, **kw):
    return N.unbinding_time(phase, sigma, 7, 0, every=2.0, **TINY, **kw)


def test_sigma_zero_is_censored():
    r = _run("opposite", 0.0, t_max=10.0)
    assert r.censored and r.event == "" and r.time == 10.0
    assert abs(r.d_last - N.BOUND["opposite"]) < N.BAND * N.BOUND["opposite"]


def test_large_noise_unbinds_early():
    # sigma = 2: the nodal increment per step is sqrt(dt/m) * 2 ~ 1, twice the oscillon's
    # height, so the cores are lost within a few records
    r = _run("like", 2.0, t_max=40.0)
    assert not r.censored and r.event in ("distance", "decayed", "third")
    assert r.time < 40.0


def test_noise_is_seeded():
    a, b = (_run("opposite", 0.3, t_max=6.0) for _ in range(2))
    assert (a.time, a.d_last) == (b.time, b.d_last)


def test_disc_average_is_a_mean():
    m = build_mesh(ContainerSpec("rectangle", lx=20.0, ly=12.0), MeshOptions(h=1.0))
    avg = N.disc_average(m.points, lumped_mass(m.points, m.triangles))
    np.testing.assert_allclose(avg @ np.ones(len(m.points)), 1.0, rtol=1e-13)
    # a linear field's disc mean is the field itself away from the walls, up to the
    # asymmetry of the node set inside the disc on an unstructured mesh (measured 0.18
    # of a mesh size here; 0.3 allowed, a tenth of the radius)
    x = m.points[:, 0]
    inner = (np.abs(x) < 5) & (np.abs(m.points[:, 1]) < 2)
    assert np.abs((avg @ x - x)[inner]).max() < 0.3


def test_persisting():
    t = [0.0, 5.0, 10.0, 15.0, 20.0, 25.0]
    assert not N.persisting(t, [0, 1, 1, 1, 1, 0.5], 0.8)       # fell back
    assert not N.persisting(t, [0, 0, 1, 1, 1, 1], 0.8)         # 15 < 20 so far
    assert N.persisting(t, [0, 1, 1, 1, 1, 1], 0.8)             # 20 above the level


def test_rate_censored_mle():
    def run(time, censored):
        return N.Unbinding("like", 0.1, 1, 0, time, censored, "" if censored else "third",
                           23.0, 0.1, 100, 1.0)
    k, err, events, at_risk = N.rate([run(100, False), run(300, False), run(400, True)])
    assert (events, at_risk) == (2, 800.0)
    assert k == pytest.approx(2 / 800) and err == pytest.approx(k / math.sqrt(2))
    k, bound, events, _ = N.rate([run(400, True)] * 2)
    assert (k, events) == (0.0, 0) and bound == pytest.approx(3 / 800)


def test_a_blow_up_is_an_event_not_a_crash():
    # sigma = 100 drives rho below zero in the first step (sigma = 20 only throws the
    # cores out of the band); the run is an event at the last good state's time (the
    # solver's guard), not an exception out of the harness
    r = _run("opposite", 100.0, t_max=20.0)
    assert (r.event, r.censored) == ("blew-up", False) and r.time < 20.0
