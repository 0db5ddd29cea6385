"""The simulator clock followed by every node."""

import time

from oboat.clock import SimClock


def test_a_node_clock_stays_with_a_simulator_slower_than_its_speedup():
    # The simulator claims 40x but manages 20x: ticks every 20 ms of wall
    # time advance its time by 0.4 s, while interpolation runs at 40x.
    clock = SimClock()
    t_sim, worst, last = 0.0, 0.0, 0.0
    for _ in range(100):
        clock.tick(t_sim, speedup=40.0)
        time.sleep(0.02)
        now = clock.now()
        assert now >= last  # never backwards
        last = now
        t_sim += 0.4
        worst = max(worst, now - t_sim)
    # Ahead by at most what one interval overshoots (40x * 20 ms = 0.8 s,
    # plus sleep jitter), not by the 40 s that 100 accumulated overshoots make.
    assert worst < 3.0, worst
    assert clock.now() < t_sim + 3.0
