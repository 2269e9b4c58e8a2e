"""Which contact rows are the same pose: distinct poses and bit-identical rows.

Repeating a pose averages its noise but adds no geometry: an offset the poses
cannot identify stays unidentifiable however often they are repeated. So the
solver counts distinct poses, not rows. Two readings are the same pose when
every joint agrees within the encoder resolution
(``calibration.identify.noise.ENCODER_RESOLUTION_RAD``); poses chained by such
agreements form one pose (so the count never overstates).

Bit-identical rows (same plate, every reading equal to the last bit) are a
separate finding: a real re-probe never reproduces a float reading exactly,
so such a row is a copy (a file written twice, rows pasted again), not a
second measurement.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from calibration.identify.noise import ENCODER_RESOLUTION_RAD


@dataclass(frozen=True, eq=False, kw_only=True)
class Repeats:
    """How the rows of a set of contacts repeat one another.

    Attributes
    ----------
    pose : ndarray, shape (n_contacts,), int
        Label of each row's distinct pose (0 .. n_poses - 1).
    copies : tuple of (int, int)
        ``(row, first)`` for every row that repeats the earlier row ``first``
        bit for bit (0-based row indices of the samples, as in ``outliers``).
    n_poses : int
        Number of distinct poses among all rows.
    """

    pose: np.ndarray
    copies: tuple[tuple[int, int], ...]
    n_poses: int

    def n_poses_in(self, rows: np.ndarray) -> int:
        """Return the number of distinct poses among ``rows`` (a boolean mask (n_contacts,))."""
        if self.n_poses == len(self.pose):  # every row its own pose: no search needed
            return int(np.count_nonzero(rows))
        return len(np.unique(self.pose[rows]))


def find_repeats(
    plate_index: np.ndarray, q_read: np.ndarray, resolution: float = ENCODER_RESOLUTION_RAD
) -> Repeats:
    """Return the distinct poses and the bit-identical rows of these contacts.

    Parameters
    ----------
    plate_index : ndarray, shape (n_contacts,), int
    q_read : ndarray, shape (n_contacts, 6)
        Joint readings [rad].
    resolution : float
        Readings that differ by at most this on every joint are one pose [rad].

    Contacts spread over the workspace are told apart by one sort of the
    first joint (:func:`_none_near`); otherwise, sorted on the joint that
    varies most, every row's possible equals lie in a window of rows after it.
    """
    n = len(q_read)
    if n < 2:
        return Repeats(pose=np.arange(n), copies=(), n_poses=n)
    if _none_near(q_read, resolution):  # the usual case, in one sort
        return Repeats(pose=np.arange(n), copies=(), n_poses=n)
    lead = int(np.argmax(np.ptp(q_read, axis=0)))
    order = np.argsort(q_read[:, lead], kind="stable")
    q = q_read[order]
    ends = np.searchsorted(q[:, lead], q[:, lead] + resolution, side="right")
    near_a, near_b = [], []
    for lag in range(1, int(np.max(ends - np.arange(n), initial=1))):
        a = np.flatnonzero(np.arange(n) + lag < ends)
        near = np.all(np.abs(q[a + lag] - q[a]) <= resolution, axis=1)
        near_a.append(order[a[near]])
        near_b.append(order[a[near] + lag])
    if not sum(len(a) for a in near_a):
        return Repeats(pose=np.arange(n), copies=(), n_poses=n)
    a, b = np.concatenate(near_a), np.concatenate(near_b)
    pose = _components(a, b, n)
    same = np.all(q_read[a] == q_read[b], axis=1) & (plate_index[a] == plate_index[b])
    return Repeats(pose=pose, copies=_copies(a[same], b[same], n), n_poses=int(pose.max()) + 1)


def _none_near(q_read: np.ndarray, resolution: float) -> bool:
    """Return True when no two rows of ``q_read`` (n, 6) agree within ``resolution``.

    Sorted on the first joint, rows that agree are neighbours there. When no
    three sorted rows fit in one resolution, only adjacent rows can agree, and
    checking the few adjacent pairs that are close on the first joint decides.
    """
    first = np.sort(q_read[:, 0])
    if np.any(first[2:] - first[:-2] <= resolution):
        return False  # a crowded window: leave it to the full search
    close = np.flatnonzero(first[1:] - first[:-1] <= resolution)
    if not close.size:
        return True
    q = q_read[np.argsort(q_read[:, 0])]
    return not np.any(np.all(np.abs(q[close + 1] - q[close]) <= resolution, axis=1))


def _components(a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    """Return a label (n,) per node of the graph with edges ``a[i] - b[i]``: its component."""
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def _copies(a: np.ndarray, b: np.ndarray, n: int) -> tuple[tuple[int, int], ...]:
    """Return ``(row, first)`` for rows equal bit for bit to an earlier row.

    ``a``, ``b`` are the pairs of rows that are equal; equality is transitive,
    so each group's first row is its smallest index.
    """
    if not len(a):
        return ()
    group = _components(a, b, n)
    first = np.full(group.max() + 1, n)
    np.minimum.at(first, group, np.arange(n))
    rows = np.unique(np.concatenate([a, b]))
    copy = rows[first[group[rows]] != rows]
    return tuple((int(r), int(first[group[r]])) for r in copy)
