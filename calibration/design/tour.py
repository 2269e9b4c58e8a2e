"""The visiting order of a probing run: one short tour through the poses, chosen once.

The cost of a move is its largest joint change [rad]: the joints move together
on one profile, so the slowest sets the time. A tour is an open path (a run
ends at its last pose), built by nearest neighbour and shortened by 2-opt
(reverse a run of poses while that shortens the path). The first node is
fixed: the robot's start configuration when it is known (the route then
includes the move from it), else the first pose in canonical order.

Who chooses the order: the design (:func:`calibration.design.design.select`) returns
its poses in this order and estimates the cell time of exactly this route;
:func:`in_visiting_order` orders any other plan (random, read from a file).
:func:`calibration.probing.procedure.probe_contacts` drives a plan in the order it is
given when the plan says it is in visiting order, and otherwise computes this
tour once itself, from the robot's pose.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from calibration.design.sampler import ContactPoses

MAX_SWEEPS = 1000  # 2-opt sweeps: a guard against a loop, never reached in practice


def canonical_order(x: np.ndarray) -> np.ndarray:
    """Return an order of the rows of ``x`` (n, k) that depends only on their values."""
    return np.lexsort(np.round(x, 12).T[::-1])


def move_costs(q: np.ndarray) -> np.ndarray:
    """Return the cost (n, n) [rad] of each move between configurations ``q`` (n, 6)."""
    cost = np.zeros((len(q), len(q)))
    for j in range(q.shape[1]):  # joint by joint: no (n, n, 6) temporary
        np.maximum(cost, np.abs(q[:, None, j] - q[None, :, j]), out=cost)
    return cost


def path_length(cost: np.ndarray, path: np.ndarray) -> float:
    """Return the summed cost [rad] of visiting the nodes of ``path`` (m,) in order."""
    return float(np.sum(cost[path[:-1], path[1:]]))


def nearest_neighbour(cost: np.ndarray, first: int) -> np.ndarray:
    """Return the path (n,) from node ``first`` that always moves to the nearest unvisited node.

    Ties go to the lower index, so the path depends only on ``cost``.
    """
    n = len(cost)
    path = np.empty(n, dtype=int)
    path[0] = first
    visited = np.zeros(n, dtype=bool)
    visited[first] = True
    for k in range(1, n):
        row = np.where(visited, np.inf, cost[path[k - 1]])
        path[k] = int(np.argmin(row))
        visited[path[k]] = True
    return path


def two_opt(cost: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Return ``path`` (n,) shortened by 2-opt moves; its first node stays first.

    Reversing ``path[i : j + 1]`` (1 <= i < j) replaces the moves
    ``(path[i-1], path[i])`` and ``(path[j], path[j+1])`` by
    ``(path[i-1], path[j])`` and ``(path[i], path[j+1])``; the last pose has no
    move after it (the path is open). Sweeps over ``i``, making for each the
    best reversal that shortens the path by more than 1e-12 rad, until a whole
    sweep finds none (a 2-opt local optimum). A sweep costs O(n^2), and few
    sweeps are needed, so 1,000 poses take well under a second.
    """
    path = path.copy()
    n = len(path)
    for _ in range(MAX_SWEEPS):
        improved = False
        for i in range(1, n - 1):
            a, b = path[i - 1], path[i]
            ends = path[i + 1 :]  # path[j] for j = i+1 .. n-1
            after = path[i + 2 :]  # path[j+1]; the last j has none
            gain = cost[a, b] - cost[a, ends]
            gain[:-1] += cost[ends[:-1], after] - cost[b, after]
            k = int(np.argmax(gain))
            if gain[k] > 1e-12:
                path[i : i + k + 2] = path[i : i + k + 2][::-1]
                improved = True
        if not improved:
            break
    return path


def _nodes(q: np.ndarray, q_start: np.ndarray | None) -> tuple[np.ndarray, int, int]:
    """Return the move costs of a route's nodes, its first node and how many precede the poses.

    With ``q_start`` the start is node 0 and the poses follow (offset 1);
    without, the nodes are the poses and the first is the canonical first.
    """
    q = np.asarray(q, dtype=float)
    if q_start is None:
        return move_costs(q), int(canonical_order(q)[0]), 0
    nodes = np.vstack([np.asarray(q_start, dtype=float)[None], q])
    return move_costs(nodes), 0, 1


def nearest_neighbour_route(
    q: np.ndarray, q_start: np.ndarray | None = None
) -> tuple[np.ndarray, float]:
    """Return the nearest-neighbour order of the poses (n,) and its route length [rad].

    The route :func:`visiting_order` starts from and never lengthens; arguments
    as there.
    """
    if len(q) == 0:
        return np.zeros(0, dtype=int), 0.0
    cost, first, shift = _nodes(q, q_start)
    path = nearest_neighbour(cost, first)
    return path[shift:] - shift, path_length(cost, path)


def visiting_order(q: np.ndarray, q_start: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """Return a short visiting order of the poses (n,) and the length of its route [rad].

    Nearest neighbour, then :func:`two_opt`.

    Parameters
    ----------
    q : ndarray, shape (n_poses, 6)
        Model joint angles of the poses [rad].
    q_start : ndarray, shape (6,), optional
        Model joint angles the robot starts from [rad]. When given the route
        starts there and its length includes the move to the first pose; when
        not, the route starts at the first pose in canonical order.
    """
    if len(q) == 0:
        return np.zeros(0, dtype=int), 0.0
    cost, first, shift = _nodes(q, q_start)
    path = two_opt(cost, nearest_neighbour(cost, first))
    return path[shift:] - shift, path_length(cost, path)


def in_visiting_order(poses: ContactPoses, q_start: np.ndarray | None = None) -> ContactPoses:
    """Return the poses reordered along :func:`visiting_order`, marked as in visiting order."""
    order, _ = visiting_order(poses.q, q_start)
    return replace(
        poses,
        plate_index=poses.plate_index[order],
        q=poses.q[order],
        tcp=poses.tcp[order],
        approach=poses.approach[order],
        in_visiting_order=True,
    )
