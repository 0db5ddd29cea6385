"""Choose which regions to visit when not all fit the energy budget (orienteering).

Nodes have an energy cost to visit (their strip pattern, ``node_wh``) and a
value; edges have a transit energy ``edge_wh``. The path runs from a start
node to an end node (the dock). We maximise the total value of the visited
nodes subject to ``path energy <= budget``, and among equal values prefer the
cheaper path — never "visit in tour order until the battery runs out".

- up to :data:`EXACT_MAX` candidates: exact, from one Held–Karp table (it
  holds the cheapest path through every subset at once);
- beyond: greedy insertion by value per added Wh, re-ordering by the TSP
  heuristic, then swap moves (drop a lower-value node, insert a higher-value
  one, refill greedily) while the value grows.
"""

from __future__ import annotations

import numpy as np

from .routing import EXACT_MAX, held_karp_table, solve_heuristic, unwind_path


def _symmetric_cost(edge_wh: np.ndarray, node_wh: np.ndarray) -> np.ndarray:
    # Half of each node's cost on each incident edge: a path start..end then
    # costs its edges plus its inner nodes (start and end have node_wh 0).
    return edge_wh + (node_wh[:, None] + node_wh[None, :]) / 2.0


def path_energy_wh(edge_wh, node_wh, path) -> float:
    """Edges plus inner nodes of ``path``, Wh."""
    p = np.asarray(path, int)
    e = float(np.sum(np.asarray(edge_wh)[p[:-1], p[1:]]))
    return e + float(np.sum(np.asarray(node_wh)[p[1:-1]]))


def select_by_value(edge_wh, node_wh, values, budget_wh: float, start: int, end: int,
                    candidates=None, seed: int = 0, exact_max: int = EXACT_MAX) -> list[int]:
    """The most valuable path start -> chosen nodes -> end within the budget.

    Parameters
    ----------
    edge_wh : array (n, n)
        Transit energy between nodes, Wh (symmetric).
    node_wh : array (n,)
        Energy to survey each node, Wh (ignored for start and end).
    values : array (n,)
        Value of each node (>= 0).
    budget_wh : float
        Energy the path may use, Wh.
    start, end : int
    candidates : iterable of int, optional
        Nodes that may be visited (default: all but start and end).

    Returns
    -------
    list of int: the path (start ... end). Just ``[start, end]`` when nothing
    fits; the caller decides what to do when even that exceeds the budget.
    """
    E = np.asarray(edge_wh, float)
    w = np.asarray(node_wh, float).copy()
    v = np.asarray(values, float)
    w[[start, end]] = 0.0
    if candidates is None:
        candidates = [i for i in range(len(E)) if i not in (start, end)]
    cand = [int(c) for c in candidates if c not in (start, end)]
    if not cand:
        return [start, end]
    d = _symmetric_cost(E, w)
    if len(cand) <= exact_max:
        return _select_exact(d, v, budget_wh, start, end, cand)
    return _select_heuristic(d, v, budget_wh, start, end, cand, seed)


def _select_exact(d, v, budget, start, end, cand):
    m = len(cand)
    dp, parent = held_karp_table(d, start, cand)
    idx = np.asarray(cand)
    close = dp + d[idx, end][None, :]
    best_j = np.argmin(close, axis=1)
    cost = close[np.arange(len(close)), best_j]
    cost[0] = d[start, end]
    masks = np.arange(1 << m)
    value = np.zeros(1 << m)
    for j in range(m):
        value += ((masks >> j) & 1) * v[cand[j]]
    ok = cost <= budget + 1e-9
    if not ok.any():
        return [start, end]
    # Most value first, then least energy.
    order = np.lexsort((cost[ok], -value[ok]))
    mask = int(masks[ok][order[0]])
    if mask == 0:
        return [start, end]
    return [start, *unwind_path(parent, mask, int(best_j[mask]), cand), end]


def _cost(d, path) -> float:
    p = np.asarray(path, int)
    return float(np.sum(d[p[:-1], p[1:]]))


def _insertion(d, path, todo):
    """Cheapest insertion cost and position of every node of ``todo``."""
    p = np.asarray(path, int)
    a, b = p[:-1], p[1:]
    t = np.asarray(todo, int)
    delta = d[a][:, t] + d[t][:, b].T - d[a, b][:, None]
    where = np.argmin(delta, axis=0)
    return delta[where, np.arange(len(t))], where


def _fill(d, v, budget, path, todo):
    """Greedy insertion by value per added Wh while something fits."""
    path = list(path)
    todo = list(todo)
    cost = _cost(d, path)
    while todo:
        delta, where = _insertion(d, path, todo)
        fits = cost + delta <= budget + 1e-9
        if not fits.any():
            break
        ratio = np.where(fits, v[todo] / np.maximum(delta, 1e-9), -np.inf)
        k = int(np.argmax(ratio))
        path.insert(int(where[k]) + 1, todo[k])
        cost += float(delta[k])
        todo.pop(k)
    return path, todo


def _reorder(d, path, seed):
    if len(path) <= 3:
        return path
    better = solve_heuristic(d, path[0], path[-1], nodes=path[1:-1], seed=seed, init=path,
                             max_kicks=20 * len(path))
    return better if _cost(d, better) < _cost(d, path) else path


def _select_heuristic(d, v, budget, start, end, cand, seed):
    full = solve_heuristic(d, start, end, nodes=cand, seed=seed)
    if _cost(d, full) <= budget + 1e-9:
        return full
    path, todo = _fill(d, v, budget, [start, end], cand)
    path = _reorder(d, path, seed)
    path, todo = _fill(d, v, budget, path, todo)
    improved = True
    rounds = 0
    while improved and todo and rounds < 4 * len(cand):
        improved = False
        rounds += 1
        kept = sorted(path[1:-1], key=lambda i: v[i])
        for i in kept:
            better = [j for j in todo if v[j] > v[i]]
            if not better:
                continue
            trial = [x for x in path if x != i]
            base = _cost(d, trial)
            delta, where = _insertion(d, trial, better)
            fits = base + delta <= budget + 1e-9
            if not fits.any():
                continue
            vals = np.where(fits, v[better], -np.inf)
            k = int(np.argmax(vals))
            trial.insert(int(where[k]) + 1, better[k])
            rest = [j for j in todo if j != better[k]] + [i]
            trial, rest = _fill(d, v, budget, _reorder(d, trial, seed), rest)
            if v[trial[1:-1]].sum() > v[path[1:-1]].sum() + 1e-12:
                path, todo = trial, rest
                improved = True
                break
    return _reorder(d, path, seed)
