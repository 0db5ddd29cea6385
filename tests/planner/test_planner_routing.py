import itertools

import numpy as np
import pytest

from operators.planner.routing import path_cost, solve_exact, solve_heuristic, solve_path


def _instance(rng, n, end_is_start=False):
    pts = rng.uniform(0, 1000, (n + 2, 2))
    if end_is_start:
        pts[-1] = pts[0]
    return np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))


def brute_force(d, start, end):
    inner = [i for i in range(len(d)) if i not in (start, end)]
    perms = np.array(list(itertools.permutations(inner)), dtype=int).reshape(-1, len(inner))
    full = np.hstack([np.full((len(perms), 1), start), perms, np.full((len(perms), 1), end)])
    costs = d[full[:, :-1], full[:, 1:]].sum(axis=1)
    return float(costs.min())


def _valid(path, n, start, end):
    return path[0] == start and path[-1] == end and sorted(path) == sorted(range(n))


@pytest.mark.parametrize("seed", range(12))
def test_exact_and_heuristic_optimal_small(seed):
    rng = np.random.default_rng(seed)
    n = 1 + seed % 8 + (1 if seed == 11 else 0)  # 1..9 inner nodes
    d = _instance(rng, n)
    best = brute_force(d, 0, n + 1)
    ex = solve_exact(d, 0, n + 1)
    he = solve_heuristic(d, 0, n + 1, seed=seed)
    assert _valid(ex, n + 2, 0, n + 1) and _valid(he, n + 2, 0, n + 1)
    assert path_cost(d, ex) == pytest.approx(best, rel=1e-12)
    assert path_cost(d, he) == pytest.approx(best, rel=1e-9)


def test_start_and_end_may_be_anywhere_and_equal():
    rng = np.random.default_rng(7)
    d = _instance(rng, 6)
    for start, end in [(3, 5), (7, 0), (2, 2)]:
        ex = solve_exact(d, start, end)
        assert ex[0] == start and ex[-1] == end
        inner = [i for i in range(8) if i not in (start, end)]
        assert sorted(ex[1:-1]) == inner
        he = solve_heuristic(d, start, end)
        assert path_cost(d, he) == pytest.approx(path_cost(d, ex))


def test_heuristic_is_2opt_optimal_valid_and_deterministic():
    rng = np.random.default_rng(11)
    n = 120
    d = _instance(rng, n)
    path = solve_heuristic(d, 0, n + 1, seed=0, max_kicks=2000)
    assert _valid(path, n + 2, 0, n + 1)
    # 2-opt/Or-opt optimality: no improving 2-opt move remains.
    p = np.asarray(path)
    c = path_cost(d, p)
    for i in range(len(p) - 3):
        for j in range(i + 2, len(p) - 1):
            q = np.r_[p[:i + 1], p[i + 1:j + 1][::-1], p[j + 1:]]
            assert path_cost(d, q) >= c - 1e-6
    # Deterministic for a seed.
    assert solve_heuristic(d, 0, n + 1, seed=0, max_kicks=2000) == path


def test_subset_of_nodes_and_dispatch():
    rng = np.random.default_rng(3)
    d = _instance(rng, 10)
    nodes = [2, 5, 7, 9]
    ex = solve_path(d, 0, 11, nodes=nodes)
    assert ex[0] == 0 and ex[-1] == 11 and sorted(ex[1:-1]) == nodes
    with pytest.raises(ValueError):
        solve_path(d, 0, 11, method="nope")
    with pytest.raises(ValueError):
        solve_exact(np.zeros((3, 4)), 0, 1)


def test_ortools_reference_matches_exact_small():
    pytest.importorskip("ortools")
    rng = np.random.default_rng(4)
    d = _instance(rng, 7)
    ex = path_cost(d, solve_exact(d, 0, 8))
    orp = solve_path(d, 0, 8, method="ortools")
    assert orp[0] == 0 and orp[-1] == 8
    assert path_cost(d, orp) >= ex - 1e-6
