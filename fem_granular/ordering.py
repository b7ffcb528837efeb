"""A fill-reducing node order for the sparse LU: geometric nested dissection.

The implicit matrices of a step have the sparsity of the mesh graph (the ψ one in 2 x 2
blocks). Recursive bisection orders the nodes so that a sparse LU fills in less than
SuperLU's own minimum-degree ordering:

1. Split the nodes of a part at the median of their longer bounding-box axis (nodes on the
   median go to one side, so a structured grid is cut along a grid line).
2. Take as separator the endpoints, on one side, of the mesh edges that cross the split,
   choosing the smaller of the two sides.
3. Order the two halves recursively, then the separator. Stop at parts of :data:`LEAF`
   nodes or fewer.

Eliminating the halves before the separator keeps their fill apart. For a 2D mesh the
separators have O(sqrt N) nodes, and the factors have O(N log N) entries. Measured on the
Fig. 2 disk with the 2N x 2N ψ matrix, against ``MMD_AT_PLUS_A``:

- at 47,889 nodes, 16.3 M against 19.5 M entries, and the factorization 1.8x faster;
- at 147,000 nodes, 58.5 M against 73.8 M entries, the factorization 1.5x faster and a
  solve 15 % faster.

benchmarks/scaling.py has the full figures.

On small structured grids it is the other way round. On the 129² grid of
benchmarks/vs_pypde.py the 5-point pattern fills to 1.14 M entries in this order, against
0.66 M in SuperLU's. :func:`fill_reducing_order` therefore keeps nested dissection only
where it fills less. The test is a trial LU of the scalar N x N matrix, which predicts the
ψ factors: 2.56 M against 4.52 M there.

For Lagrange elements of order 2-4 it loses everywhere it was measured: their many dofs
per edge and cell widen the separators (every dof of the cells on one side of the cut
enters). The ρ factor on the Fig. 2 disk (2026-12-24), this order against
``MMD_AT_PLUS_A``: 13.5 M against 11.7 M entries at 10^5 P2 dofs, 50.4 M against 42.9 M
at 3·10^5 P2 (the solve 109 against 77 ms), 19.7 M against 10.7 M at 10^5 P3 and
25.9 M against 10.6 M at 10^5 P4; the complex ψ factor follows (13.5 M against 11.7 M at
10^5 P2). So at those orders SuperLU's own order is taken without a trial.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["COMPARE_UP_TO", "LEAF", "fill_reducing_order", "nested_dissection"]

#: Parts this small are not split further (their internal order hardly matters).
LEAF = 64
#: Up to this many nodes, nested dissection must beat SuperLU's order on a trial LU to be used.
COMPARE_UP_TO = 300_000


def nested_dissection(points: np.ndarray, adjacency: sp.spmatrix, leaf: int = LEAF
                      ) -> np.ndarray:
    """Nested-dissection order of the nodes (module docstring).

    Parameters
    ----------
    points
        Node coordinates, (N, 2).
    adjacency
        Any N x N matrix with the mesh's sparsity (the stiffness matrix will do).
    leaf
        Parts of at most this many nodes are kept in their given order.

    Returns
    -------
    numpy.ndarray
        A permutation ``perm`` of ``range(N)``: node ``perm[k]`` is eliminated k-th.
    """
    n = len(points)
    upper = sp.triu(sp.coo_matrix(adjacency), k=1)
    edges = np.column_stack([upper.row, upper.col]).astype(np.int64)
    left = np.zeros(n, dtype=bool)        # scratch, valid for the part being split
    cut = np.zeros(n, dtype=bool)
    parts: list[np.ndarray] = []

    def split(idx: np.ndarray, e: np.ndarray) -> None:
        if len(idx) <= leaf:
            parts.append(idx)
            return
        p = points[idx]
        axis = int(np.argmax(np.ptp(p, axis=0)))
        # by value, so that a grid line is cut cleanly; by rank if ties leave a side empty
        x = p[:, axis]
        side = x <= np.median(x)
        if side.all() or not side.any():
            side = np.zeros(len(idx), dtype=bool)
            side[np.argsort(x, kind="stable")[: len(idx) // 2]] = True
        left[idx] = side
        crossing = e[left[e[:, 0]] != left[e[:, 1]]]
        on_left = left[crossing[:, 0]]
        lefts = np.unique(np.where(on_left, crossing[:, 0], crossing[:, 1]))
        rights = np.unique(np.where(on_left, crossing[:, 1], crossing[:, 0]))
        sep = lefts if len(lefts) <= len(rights) else rights
        cut[sep] = True
        inner_l = idx[left[idx] & ~cut[idx]]
        inner_r = idx[~left[idx] & ~cut[idx]]
        keep = ~(cut[e[:, 0]] | cut[e[:, 1]])
        e_l = e[keep & left[e[:, 0]] & left[e[:, 1]]]
        e_r = e[keep & ~left[e[:, 0]] & ~left[e[:, 1]]]
        cut[sep] = False
        split(inner_l, e_l)
        split(inner_r, e_r)
        parts.append(sep)

    split(np.arange(n), edges)
    return np.concatenate(parts) if parts else np.arange(0)


def fill_reducing_order(points: np.ndarray, trial: sp.spmatrix,
                        factorize, order: int = 1) -> np.ndarray | None:
    """The node order for the LU of the step matrices: nested dissection, or None for
    SuperLU's own (``MMD_AT_PLUS_A``) where that fills less.

    At element orders 2 and above SuperLU's own, without a trial (module docstring). At
    P1, up to :data:`COMPARE_UP_TO` nodes the two are compared on a trial LU of
    ``trial``; above that, nested dissection is taken without a trial, because it has
    won on every P1 mesh measured there and a trial would cost about 10 % of the setup.

    Parameters
    ----------
    points
        Node (dof) coordinates.
    trial
        A matrix with the sparsity of the step matrices: the mass plus the stiffness.
    factorize
        ``fem_granular.stepper.factorize(A, perm=None)``.
    order
        The element order of the dofs.
    """
    if order > 1:
        return None
    perm = nested_dissection(points, trial)
    if len(points) > COMPARE_UP_TO:
        return perm
    return perm if factorize(trial, perm).nnz < factorize(trial).nnz else None
