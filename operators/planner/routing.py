"""Open-path TSP: from a start node through every other node to an end node.

``dist`` is a full (n, n) matrix of travel costs (metres or Wh; symmetric is
assumed by the local search); ``start`` and ``end`` are node indices (they
may be the same node for a closed tour). Solvers:

- :func:`solve_exact`: Held–Karp dynamic programme, O(2^m m^2) for m inner
  nodes, vectorised per subset size; used up to :data:`EXACT_MAX` nodes.
- :func:`solve_heuristic`: iterated local search — nearest-neighbour start,
  2-opt and Or-opt (segments of 1–3 nodes, both orientations) on K-nearest
  neighbour lists with don't-look bits, perturbed by local double-bridge
  kicks (random segments or edges near one node in space), accepting tours
  no worse than the current one or within 0.1 % of the best, in two
  independent chains. Deterministic for a seed.
- :func:`solve_ortools`: OR-Tools routing (reference and optional solver).
"""

from __future__ import annotations

import time

import numpy as np

#: Largest number of inner nodes solved exactly by default.
EXACT_MAX = 12


def path_cost(dist: np.ndarray, path) -> float:
    """Sum of ``dist`` along ``path`` (a sequence of node indices)."""
    p = np.asarray(path, dtype=int)
    return float(np.sum(dist[p[:-1], p[1:]])) if len(p) > 1 else 0.0


def _inner(n: int, start: int, end: int, nodes=None) -> list[int]:
    if nodes is None:
        nodes = range(n)
    return [int(v) for v in nodes if v != start and v != end]


def _check(dist: np.ndarray, start: int, end: int) -> np.ndarray:
    d = np.asarray(dist, dtype=float)
    if d.ndim != 2 or d.shape[0] != d.shape[1]:
        raise ValueError(f"dist must be square, got shape {d.shape}")
    n = d.shape[0]
    if not (0 <= start < n and 0 <= end < n):
        raise ValueError(f"start {start} / end {end} out of range for {n} nodes")
    if np.isnan(d).any():
        raise ValueError("dist contains NaN")
    return d


def held_karp_table(dist: np.ndarray, start: int, inner: list[int]):
    """Held–Karp table over ``inner``: ``dp[mask, j]`` = cheapest path from
    ``start`` through the nodes of ``mask`` ending at ``inner[j]``; ``parent``
    holds the previous node's position (-1 = start)."""
    m = len(inner)
    idx = np.asarray(inner, dtype=int)
    d = dist[np.ix_(idx, idx)]
    full = 1 << m
    dp = np.full((full, m), np.inf)
    parent = np.full((full, m), -1, dtype=np.int16)
    for j in range(m):
        dp[1 << j, j] = dist[start, idx[j]]
    masks = np.arange(full)
    pop = np.zeros(full, dtype=int)
    for j in range(m):
        pop += (masks >> j) & 1
    for size in range(2, m + 1):
        layer = masks[pop == size]
        for j in range(m):
            ms = layer[(layer >> j) & 1 == 1]
            prev = ms ^ (1 << j)
            cand = dp[prev] + d[:, j][None, :]
            best = np.argmin(cand, axis=1)
            dp[ms, j] = cand[np.arange(len(ms)), best]
            parent[ms, j] = best
    return dp, parent


def unwind_path(parent: np.ndarray, mask: int, j: int, inner: list[int]) -> list[int]:
    """The inner nodes of the Held–Karp path for ``mask`` ending at ``inner[j]``, in order."""
    out = []
    while j >= 0:
        out.append(inner[j])
        pj = int(parent[mask, j])
        mask ^= 1 << j
        j = pj if mask else -1
    return out[::-1]


def solve_exact(dist, start: int, end: int, nodes=None) -> list[int]:
    """Optimal open path start -> all ``nodes`` -> end (Held–Karp).

    Parameters
    ----------
    dist : array (n, n)
    start, end : int
    nodes : iterable of int, optional
        The nodes to visit (default: all but start and end).

    Returns
    -------
    list of int: the path, starting with ``start`` and ending with ``end``.
    """
    d = _check(dist, start, end)
    inner = _inner(len(d), start, end, nodes)
    if not inner:
        return [start, end]
    if len(inner) > 20:
        raise ValueError(f"exact solver limited to 20 nodes, got {len(inner)}")
    dp, parent = held_karp_table(d, start, inner)
    full = (1 << len(inner)) - 1
    close = dp[full] + d[np.asarray(inner), end]
    j = int(np.argmin(close))
    return [start, *unwind_path(parent, full, j, inner), end]


# ------------------------------------------------------------------ heuristic


def _nearest_neighbour(D, start: int, end: int, inner: list[int]) -> list[int]:
    left = set(inner)
    path = [start]
    here = start
    while left:
        row = D[here]
        nxt = min(left, key=row.__getitem__)
        left.discard(nxt)
        path.append(nxt)
        here = nxt
    path.append(end)
    return path


class _LocalSearch:
    """2-opt + Or-opt on a linear path whose two ends stay fixed."""

    def __init__(self, D: list[list[float]], neigh: list[list[int]], path: list[int]):
        self.D = D
        self.neigh = neigh
        self.path = path
        self.n = len(path)
        self.pos = [0] * len(path)
        self._reindex(0, len(path) - 1)

    def _reindex(self, lo: int, hi: int) -> None:
        p, pos = self.path, self.pos
        for i in range(lo, hi + 1):
            pos[p[i]] = i

    def _reverse(self, i: int, j: int) -> None:
        """Reverse path[i..j] (inclusive)."""
        self.path[i:j + 1] = self.path[i:j + 1][::-1]
        self._reindex(i, j)

    def run(self, active: list[int]) -> float:
        """Improve until no move helps; returns the total gain."""
        D, neigh, pos = self.D, self.neigh, self.pos
        n = self.n
        queue = list(dict.fromkeys(active))
        queued = set(queue)
        gain_total = 0.0
        while queue:
            a = queue.pop()
            queued.discard(a)
            touched = self._improve(a, D, neigh, pos, n)
            if touched:
                gain_total += touched[0]
                for v in touched[1]:
                    if v not in queued:
                        queue.append(v)
                        queued.add(v)
                if a not in queued:
                    queue.append(a)
                    queued.add(a)
        return gain_total

    def _improve(self, a, D, neigh, pos, n):
        p = self.path
        i = pos[a]
        Da = D[a]
        # 2-opt, successor side: edges (a, b) and (c, c') -> (a, c), (b, c').
        if i < n - 1:
            b = p[i + 1]
            dab = Da[b]
            for c in neigh[a]:
                g1 = dab - Da[c]
                if g1 <= 1e-12:
                    break
                j = pos[c]
                if j > i + 1 and j < n - 1:
                    c2 = p[j + 1]
                    delta = g1 + D[c][c2] - D[b][c2]
                    if delta > 1e-9:
                        self._reverse(i + 1, j)
                        return delta, (a, b, c, c2)
                elif j < i and j < n - 1:
                    c2 = p[j + 1]
                    # edges (c, c2) at j and (a, b) at i -> (c, a), (c2, b)
                    delta = g1 + D[c][c2] - D[c2][b]
                    if delta > 1e-9 and c2 != a:
                        self._reverse(j + 1, i)
                        return delta, (a, b, c, c2)
        # 2-opt, predecessor side: edges (b, a) and (c', c) -> (a, c), (b, c').
        if i > 0:
            b = p[i - 1]
            dab = Da[b]
            for c in neigh[a]:
                g1 = dab - Da[c]
                if g1 <= 1e-12:
                    break
                j = pos[c]
                if j > i and j > 0:
                    c2 = p[j - 1]
                    if c2 == a:
                        continue
                    delta = g1 + D[c2][c] - D[b][c2]
                    if delta > 1e-9:
                        self._reverse(i, j - 1)
                        return delta, (a, b, c, c2)
                elif j < i - 1 and j > 0:
                    c2 = p[j - 1]
                    delta = g1 + D[c2][c] - D[c2][b]
                    if delta > 1e-9:
                        self._reverse(j, i - 1)
                        return delta, (a, b, c, c2)
        # Or-opt: move the segment path[i..i+k-1] (k = 1..3) next to a
        # neighbour c of one of its ends x; a move can only gain when the new
        # edge (x, c) is shorter than what removing the segment saves.
        for k in (1, 2, 3):
            e = i + k - 1
            if i < 1 or e > n - 2:
                break
            s1, sk = a, p[e]
            prv, nxt = p[i - 1], p[e + 1]
            remove_gain = D[prv][s1] + D[sk][nxt] - D[prv][nxt]
            if remove_gain <= 1e-9:
                continue
            best = None
            for x, y in ((s1, sk), (sk, s1)):
                Dx, Dy = D[x], D[y]
                for c in neigh[x]:
                    dxc = Dx[c]
                    if dxc >= remove_gain:
                        break
                    q0 = pos[c]
                    if i <= q0 <= e:
                        continue
                    # c - x ... y - c_next  (insert after c)
                    if q0 < n - 1 and q0 != i - 1:
                        w = p[q0 + 1]
                        delta = remove_gain - (dxc + Dy[w] - D[c][w])
                        if delta > 1e-9 and (best is None or delta > best[0]):
                            best = (delta, q0, x == sk)
                    # c_prev - y ... x - c  (insert before c)
                    if q0 > 0 and q0 - 1 != e:
                        u = p[q0 - 1]
                        delta = remove_gain - (dxc + Dy[u] - D[u][c])
                        if delta > 1e-9 and (best is None or delta > best[0]):
                            best = (delta, q0 - 1, x == s1)
            if best is not None:
                delta, q, flip = best
                seg = p[i:e + 1]
                if flip:
                    seg = seg[::-1]
                u, w = p[q], p[q + 1]
                if q < i:
                    self.path[q + 1:e + 1] = seg + p[q + 1:i]
                    self._reindex(q + 1, e)
                else:
                    self.path[i:q + 1] = p[e + 1:q + 1] + seg
                    self._reindex(i, q)
                return delta, (prv, nxt, s1, sk, u, w)
        return None


def solve_heuristic(dist, start: int, end: int, nodes=None, seed: int = 0,
                    max_kicks: int | None = None, time_limit_s: float | None = None,
                    k_neighbours: int = 10, init: list[int] | None = None,
                    accept_slack: float = 0.001, chains: int = 2) -> list[int]:
    """Good open path start -> nodes -> end by iterated local search.

    Parameters
    ----------
    dist : array (n, n)
        Symmetric travel costs.
    start, end : int
    nodes : iterable of int, optional
        The nodes to visit (default: all but start and end).
    seed : int
        Seed of the kicks.
    max_kicks : int, optional
        Number of perturbations (default 40 per inner node).
    time_limit_s : float, optional
        Stop kicking after this much compute time.
    k_neighbours : int
        Length of the candidate lists.
    init : list of int, optional
        A starting path (start ... end) to improve instead of nearest neighbour.
    accept_slack : float
        A kicked tour is also accepted when within this fraction of the best.
    chains : int
        Independent search chains sharing the kicks (and the time limit).

    Returns
    -------
    list of int: the path, starting with ``start`` and ending with ``end``.
    """
    d = _check(dist, start, end)
    inner = _inner(len(d), start, end, nodes)
    m = len(inner)
    if m <= 1:
        return [start, *inner, end]
    idx = np.asarray([start, *inner, end]) if start != end else np.asarray([start, *inner])
    sub = d[np.ix_(idx, idx)]
    if start == end:
        # A closed tour: duplicate the start as the end node.
        sub = np.vstack([np.hstack([sub, sub[:, :1]]), np.hstack([sub[:1], [[0.0]]])])
        idx = np.append(idx, start)
    sub = (sub + sub.T) / 2.0
    n = len(sub)
    s_loc, e_loc = 0, n - 1
    D = sub.tolist()
    kk = min(k_neighbours, n - 1)
    order = np.argsort(sub + np.diag(np.full(n, np.inf)), axis=1)[:, :kk]
    neigh = [[int(c) for c in row] for row in order]
    if init is not None:
        back = {int(v): i for i, v in enumerate(idx[:-1])}
        path = [s_loc] + [back[int(v)] for v in init[1:-1]] + [e_loc]
        if sorted(path) != list(range(n)):
            raise ValueError("init must visit every node once, from start to end")
    else:
        path = _nearest_neighbour(D, s_loc, e_loc, list(range(1, n - 1)))
    ls = _LocalSearch(D, neigh, path)
    ls.run(list(range(n)))
    base = list(ls.path)
    best_path, best_cost = base, _cost(D, base)
    if max_kicks is None:
        max_kicks = 40 * m
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    if n - 2 >= 4:
        # Independent chains from the same local optimum: a chain stuck in a
        # deep basin costs only its share of the kicks.
        for c in range(chains):
            ls.path[:] = base
            ls._reindex(0, n - 1)
            share = max_kicks // chains + (1 if c < max_kicks % chains else 0)
            deadline = None if time_limit_s is None else t0 + time_limit_s * (c + 1) / chains
            cost, path = _kick(ls, D, neigh, rng, share, accept_slack, deadline)
            if cost < best_cost - 1e-9:
                best_cost, best_path = cost, path
    return [start, *[int(idx[v]) for v in best_path[1:-1]], end]


def _kick(ls: _LocalSearch, D, neigh, rng, max_kicks: int, slack: float, deadline):
    """Iterated local search from ``ls.path``; returns (best cost, best path)."""
    n = ls.n
    pos = ls.pos
    cost = _cost(D, ls.path)
    best_path, best_cost = list(ls.path), cost
    span = max(3, min((n - 2) // 3, 30))
    for it in range(max_kicks):
        if deadline is not None and (it & 15) == 0 and time.perf_counter() > deadline:
            break
        if it & 1:
            # A double bridge cut at edges near one random node in space: it
            # reorders segments a 2-opt/Or-opt search cannot undo, and being
            # local it is cheap to repair...
            v = int(rng.integers(1, n - 1))
            near = neigh[v]
            cuts = {pos[v]}
            for c in rng.choice(len(near), size=min(len(near), 5), replace=False):
                cuts.add(pos[near[int(c)]])
            cuts = sorted(q for q in cuts if 1 <= q <= n - 1)
            if len(cuts) < 3:
                continue
            pick = sorted(rng.choice(len(cuts), size=3, replace=False))
            p1, p2, p3 = (cuts[int(j)] for j in pick)
        else:
            # ... or at three edges close along the path.
            p1 = int(rng.integers(1, n - 3))
            p2 = min(p1 + int(rng.integers(1, span + 1)), n - 2)
            p3 = min(p2 + int(rng.integers(1, span + 1)), n - 1)
            if not p1 < p2 < p3:
                continue
        saved = list(ls.path)
        p = ls.path
        ends = [p[p1 - 1], p[p1], p[p2 - 1], p[p2], p[p3 - 1], p[p3]]
        delta = (D[p[p1 - 1]][p[p2]] + D[p[p3 - 1]][p[p1]] + D[p[p2 - 1]][p[p3]]
                 - D[p[p1 - 1]][p[p1]] - D[p[p2 - 1]][p[p2]] - D[p[p3 - 1]][p[p3]])
        ls.path[p1:p3] = p[p2:p3] + p[p1:p2]
        ls._reindex(p1, p3 - 1)
        new_cost = cost + delta - ls.run(ends)
        # Accept equal or better, or anything within ``slack`` of the best,
        # so the walk can cross low ridges between basins.
        if new_cost <= cost + 1e-9 or new_cost <= best_cost * (1.0 + slack):
            cost = new_cost
            if cost < best_cost - 1e-9:
                best_cost, best_path = cost, list(ls.path)
        else:
            ls.path[:] = saved
            ls._reindex(0, n - 1)
    return best_cost, best_path


def _cost(D, path) -> float:
    return sum(D[a][b] for a, b in zip(path[:-1], path[1:]))


# ------------------------------------------------------------------- OR-Tools


class OrToolsRouting:
    """An OR-Tools routing model over integer arc costs, one vehicle per start/end.

    Parameters
    ----------
    cost_rows : list[list[int]]
        ``cost_rows[i][j]``: the integer cost of arc i -> j between nodes.
    starts, ends : list[int]
        Each vehicle's start and end node.

    Attributes
    ----------
    manager, model : the OR-Tools index manager and routing model (for
        dimensions and disjunctions).
    transit : int
        The registered arc-cost callback's index.
    """

    def __init__(self, cost_rows: list[list[int]], starts: list[int], ends: list[int]):
        from ortools.constraint_solver import pywrapcp

        self.manager = pywrapcp.RoutingIndexManager(len(cost_rows), len(starts), starts, ends)
        self.model = pywrapcp.RoutingModel(self.manager)

        def cost(i, j):
            return cost_rows[self.manager.IndexToNode(i)][self.manager.IndexToNode(j)]

        self._cost = cost  # the solver calls back into it: it must live as long as the model
        self.transit = self.model.RegisterTransitCallback(cost)
        self.model.SetArcCostEvaluatorOfAllVehicles(self.transit)

    def solve(self, guided: bool, time_limit_s: float | None):
        """Path cheapest arc, then local search (guided local search when ``guided``)
        within ``time_limit_s`` (None: to a local optimum); the solution or None."""
        from ortools.constraint_solver import pywrapcp, routing_enums_pb2

        params = pywrapcp.DefaultRoutingSearchParameters()
        params.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
        if guided:
            params.local_search_metaheuristic = (
                routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH)
        if time_limit_s is not None:
            params.time_limit.FromMilliseconds(int(1000 * time_limit_s))
        return self.model.SolveWithParameters(params)

    def visits(self, solution, vehicle: int) -> list[int]:
        """The nodes ``vehicle`` visits between its start and its end."""
        out = []
        i = solution.Value(self.model.NextVar(self.model.Start(vehicle)))
        while not self.model.IsEnd(i):
            out.append(self.manager.IndexToNode(i))
            i = solution.Value(self.model.NextVar(i))
        return out


def solve_ortools(dist, start: int, end: int, nodes=None, metaheuristic: str = "default",
                  time_limit_s: float | None = None, scale: float = 1000.0) -> list[int]:
    """Open path by OR-Tools routing (integer costs: ``dist * scale``).

    ``metaheuristic``: "default" (first solution by path cheapest arc, then
    local search to a local optimum) or "gls" (guided local search until
    ``time_limit_s``).
    """
    d = _check(dist, start, end)
    inner = _inner(len(d), start, end, nodes)
    if not inner:
        return [start, end]
    if metaheuristic not in ("default", "gls"):
        raise ValueError(f"metaheuristic must be 'default' or 'gls', got {metaheuristic!r}")
    idx = [start, *inner] + ([end] if end != start else [])
    n = len(idx)
    sub = np.rint(d[np.ix_(idx, idx)] * scale).astype(np.int64)
    e_loc = n - 1 if end != start else 0
    routing = OrToolsRouting(sub.tolist(), [0], [e_loc])
    guided = metaheuristic == "gls"
    sol = routing.solve(guided, (time_limit_s or 1.0) if guided else time_limit_s)
    if sol is None:
        raise RuntimeError("OR-Tools found no route")
    return [start, *[idx[k] for k in routing.visits(sol, 0)], end]


def solve_path(dist, start: int, end: int, nodes=None, method: str = "auto", seed: int = 0,
               time_limit_s: float | None = None) -> list[int]:
    """Open path start -> nodes -> end with the chosen solver.

    ``method``: "auto" (exact up to :data:`EXACT_MAX` inner nodes, else the
    heuristic), "exact", "heuristic", "ortools" (default search) or
    "ortools-gls".
    """
    d = _check(dist, start, end)
    m = len(_inner(len(d), start, end, nodes))
    if method == "auto":
        method = "exact" if m <= EXACT_MAX else "heuristic"
    if method == "exact":
        return solve_exact(d, start, end, nodes)
    if method == "heuristic":
        return solve_heuristic(d, start, end, nodes, seed=seed, time_limit_s=time_limit_s)
    if method == "ortools":
        return solve_ortools(d, start, end, nodes, time_limit_s=time_limit_s)
    if method == "ortools-gls":
        return solve_ortools(d, start, end, nodes, metaheuristic="gls", time_limit_s=time_limit_s)
    raise ValueError(f"unknown TSP method {method!r}")
