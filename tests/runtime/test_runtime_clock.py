"""The simulator clock followed by every node."""

import time

from oboat.clock import SimClock


def test_a_node_clock_stays_with_a_simulator_slower_than_its_speedup():
    # The simulator claims 40x but manages 20x: ticks every 20 ms of wall
    # time advance its time by 0.4 s, while interpolation runs at 40x.
    clock = SimClock()
    t_sim, last, lead = 0.0, 0.0, 0.0
    for _ in range(100):
        clock.tick(t_sim, speedup=40.0)
        w0 = time.monotonic()
        time.sleep(0.02)
        now = clock.now()
        waited_s = time.monotonic() - w0
        assert now >= last  # never backwards
        last = now
        # Ahead of the last tick by this interval's extrapolation (40x the
        # wall time since it, however long the sleep really took, give or
        # take 5 ms of scheduling) or by the time already read, held: the
        # overshoots do not add up (100 of them would be 40 s).
        bound = max(40.0 * (waited_s + 0.005), lead - 0.4) + 0.05
        lead = now - t_sim
        assert lead <= bound, (now, t_sim, waited_s, bound)
        t_sim += 0.4
    assert clock.now() < t_sim + 3.0


def test_a_node_clock_runs_no_further_than_the_ticks_lead():
    # A process that waited for a core (here: 50 ms with no tick at 60x, 3 s
    # of interpolation) reads at most lead_s past the last tick it got.
    clock = SimClock()
    clock.tick(100.0, speedup=60.0, lead_s=0.5)
    time.sleep(0.05)
    assert clock.now() == 100.5
    clock.tick(100.25, speedup=60.0, lead_s=0.5)  # the clock never goes back
    assert clock.now() == 100.5
    time.sleep(0.05)
    assert clock.now() == 100.75
    clock.tick(101.0, speedup=0.0)  # the world waits: the clock stops where it is
    time.sleep(0.02)
    assert clock.now() == 101.0
    # Without a lead (an older simulator), interpolation is not capped.
    clock.tick(102.0, speedup=60.0)
    time.sleep(0.05)
    assert clock.now() > 104.0
