# The baseline for bench/mission.py: the default mission (dataflow.yaml) with the planner in
# lawnmower mode (one fine zig-zag over the whole lake cut to the same energy budget, then the
# dock) and its own store paths. Same lake, seed, battery, energy model and reserve.
mission:
  name: demo-lake-baseline
  seed: 7
  # The survey area, for every operator that needs it: a simulator lake (demo, small, big,
  # shaped by the seed) or a GeoJSON file (docs/dataflow.md, mission.area).
  area: demo
  boat: boats/oboat-round.yaml   # hull, thrusters, power, battery, sensor mounts (docs/boat.md)
  clock: sim
  timeout_s: 1200
  report: {store: out/baseline.db, out: out/report-baseline}

hosts:
  shore:  {listen: ["tcp/127.0.0.1:7447"]}
  boat-1: {boat: b1, connect: ["tcp/127.0.0.1:7447"]}

operators:
  # `nice: 10` on the batch work (model fits, planning, recording, drawing): on a busy CPU
  # the simulator, the drivers and the pilot get the cores first (docs/dataflow.md).
  # The simulated lake and boat, up to 60x faster than real time (it slows down when the
  # CPU cannot keep up); serves the emulated serial devices on 127.0.0.1:5601-5614. The
  # sensor rates are those of a low-cost boat (2 Hz GPS, 5 Hz compass, 2 Hz sounder), the
  # ground truth is kept once a second, and the hull is integrated in 0.1 s steps: what
  # lets 2 cores run the mission at 50x and more (docs/benchmarks-mission.md).
  world:    {run: operators.sim.world_op, on: shore,
             with: {speedup: 60, echogram: false, gps_period_s: 0.5,
                    heading_period_s: 0.2, sonar_period_s: 0.5, truth_period_s: 1.0,
                    world: {physics_dt_s: 0.1}}}

  # Boat: drivers read the emulated devices through the same code as real serial ports.
  gps:      {run: operators.sensors.gps,       on: boat-1, with: {port: "socket://127.0.0.1:5601"}}
  heading:  {run: operators.sensors.heading,   on: boat-1, with: {port: "socket://127.0.0.1:5602"}}
  sonar:    {run: operators.sensors.sonar,     on: boat-1, with: {port: "socket://127.0.0.1:5603"}}
  # ESC telemetry twice a second (the controller answers every command, 5 a second).
  motors:   {run: operators.sensors.thrusters, on: boat-1,
             with: {port: "socket://127.0.0.1:5604", status_period_s: 0.5}}
  water:    {run: operators.sensors.water,     on: boat-1}
  # The pilot's watchdogs are the field's (heading 1 s, GPS 2 s hold / 5 s stop, ESC
  # telemetry 2 s): the world waits for a late heading, fix or ESC reading instead of
  # running ahead of a driver that waits for a core (docs/simulator.md, "Honest time").
  pilot:    {run: operators.control.pilot_op,  on: boat-1,
             with: {pilot: {motion: {window_s: 3.0}}}}

  # Planner and habitat model: active on shore, standby on the boat.
  # Energy per metre measured on the simulated hull (0.034 Wh/m with turns and hotel load).
  planner:  {run: operators.planner.planner_op, on: [shore, boat-1], nice: 10,
             with: {energy: {wh_per_m: 0.03}, spacing_m: 30, threshold: 0.7, k: 8,
                    max_passes: 3, mode: lawnmower, lawnmower_spacing_m: 10.0}}
  habitat:  {run: operators.habitat.habitat_op, on: [shore, boat-1], nice: 10}

  # Every sample is kept on the boat and on shore. The shore's store subscribes to the
  # mission's data only: the control loop's traffic (compass, thruster commands, ESC
  # telemetry, 12 messages a second) stays in the boat's store and off the shore link.
  store-boat:  {run: operators.recorder.recorder_op, on: boat-1, nice: 10, with: {path: out/baseline-boat.db}}
  store-shore: {run: operators.recorder.recorder_op, on: shore,  nice: 10,
                with: {path: out/baseline.db,
                       include: [sensor/gps, sensor/water, sensor/sonar, sensor/battery, cmd/route,
                                 cmd/mission, state/**, plan/**, habitat/**, sim/truth]}}
  viz:         {run: operators.viz.viz_op, on: shore, nice: 10, with: {save: out/baseline.rrd}}
