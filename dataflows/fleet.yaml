# Three boats and one shore station on this machine (issue #8): one simulated lake
# (the world runs all three boats), each boat its own host with its own drivers and
# pilot. `oboat check dataflows/fleet.yaml`; `oboat run dataflows/fleet.yaml`, or one
# `oboat run dataflows/fleet.yaml --host NAME` per machine.
#
# One fleet planner on shore (boat "fleet", keys oboat/fleet/...) plans for all three:
# stage 1 in three equal-area strips, stage 2 ROIs (from all boats' site predictions)
# shared by a VRP, and a boat silent for lost_after_s has its lanes or ROIs re-shared.
# Each boat keeps its own habitat model (active on shore, standby on the boat) and store.
# The fleet planner runs on shore only: a boat cut off from shore finishes the route it
# has and docks. See docs/deployment.md ("Fleets").
#
# 15x: 40 processes share 2 cores here; this file ran end to end at 15x (11.3x kept up).
#
# Ports differ from the default mission's (7447, 5601-5614) so both can run at once:
# router 7460; boat k's devices are 6601-6614 + 100 k (the world adds the offset).
mission:
  name: fleet-lake
  seed: 7
  # The survey area, for every operator that needs it: a simulator lake (demo, small, big,
  # shaped by the seed) or a GeoJSON file (docs/dataflow.md, mission.area).
  area: demo
  boat: boats/oboat-round.yaml   # hull, thrusters, power, battery, sensor mounts (docs/boat.md)
  clock: sim
  timeout_s: 1800
  report: {store: out/fleet-lake.db, out: out/fleet-report}

hosts:
  shore:  {listen: ["tcp/127.0.0.1:7460"]}
  boat-1: {boat: b1, connect: ["tcp/127.0.0.1:7460"]}
  boat-2: {boat: b2, connect: ["tcp/127.0.0.1:7460"]}
  boat-3: {boat: b3, connect: ["tcp/127.0.0.1:7460"]}

operators:
  # One world for the fleet: clock, ground truth (on its own boat's key, msg.boat says
  # which) and one set of emulated devices per boat.
  world:  {run: operators.sim.world_op, on: shore, boat: b1,
           with: {speedup: 15, echogram: false, heading_period_s: 0.2, sonar_period_s: 0.5,
                  boats: [b1, b2, b3],
                  devices: {gps: 6601, heading: 6602, sonar: 6603, motor: 6604,
                            ph: 6610, do: 6611, ec: 6612, rtd: 6613, turbidity: 6614}}}
  # Fleet-wide shore store: every boat's messages (boat "*": oboat/*/...).
  store-shore: {run: operators.recorder.recorder_op, on: shore, nice: 10, boat: "*",
                with: {path: out/fleet-lake.db}}
  planner:     {run: operators.planner.fleet_op, on: shore, nice: 10, boat: fleet,
                with: {boats: [b1, b2, b3], lost_after_s: 60,
                       planner: {energy: {wh_per_m: 0.03}}}}

  # ---- boat b1
  gps-b1:     {run: operators.sensors.gps,       on: boat-1, with: {port: "socket://127.0.0.1:6601"}}
  heading-b1: {run: operators.sensors.heading,   on: boat-1, with: {port: "socket://127.0.0.1:6602"}}
  sonar-b1:   {run: operators.sensors.sonar,     on: boat-1, with: {port: "socket://127.0.0.1:6603"}}
  motors-b1:  {run: operators.sensors.thrusters, on: boat-1, with: {port: "socket://127.0.0.1:6604"}}
  water-b1:   {run: operators.sensors.water,     on: boat-1,
               with: {ph_url: "socket://127.0.0.1:6610", do_url: "socket://127.0.0.1:6611", ec_url: "socket://127.0.0.1:6612",
                      rtd_url: "socket://127.0.0.1:6613", turbidity_url: "socket://127.0.0.1:6614"}}
  pilot-b1:   {run: operators.control.pilot_op,  on: boat-1}
  habitat-b1: {run: operators.habitat.habitat_op, on: [shore, boat-1], nice: 10, boat: b1}
  store-b1:   {run: operators.recorder.recorder_op, on: boat-1, nice: 10,
               with: {path: out/fleet-lake-b1.db, serve: true}}

  # ---- boat b2
  gps-b2:     {run: operators.sensors.gps,       on: boat-2, with: {port: "socket://127.0.0.1:6701"}}
  heading-b2: {run: operators.sensors.heading,   on: boat-2, with: {port: "socket://127.0.0.1:6702"}}
  sonar-b2:   {run: operators.sensors.sonar,     on: boat-2, with: {port: "socket://127.0.0.1:6703"}}
  motors-b2:  {run: operators.sensors.thrusters, on: boat-2, with: {port: "socket://127.0.0.1:6704"}}
  water-b2:   {run: operators.sensors.water,     on: boat-2,
               with: {ph_url: "socket://127.0.0.1:6710", do_url: "socket://127.0.0.1:6711", ec_url: "socket://127.0.0.1:6712",
                      rtd_url: "socket://127.0.0.1:6713", turbidity_url: "socket://127.0.0.1:6714"}}
  pilot-b2:   {run: operators.control.pilot_op,  on: boat-2}
  habitat-b2: {run: operators.habitat.habitat_op, on: [shore, boat-2], nice: 10, boat: b2}
  store-b2:   {run: operators.recorder.recorder_op, on: boat-2, nice: 10,
               with: {path: out/fleet-lake-b2.db, serve: true}}

  # ---- boat b3
  gps-b3:     {run: operators.sensors.gps,       on: boat-3, with: {port: "socket://127.0.0.1:6801"}}
  heading-b3: {run: operators.sensors.heading,   on: boat-3, with: {port: "socket://127.0.0.1:6802"}}
  sonar-b3:   {run: operators.sensors.sonar,     on: boat-3, with: {port: "socket://127.0.0.1:6803"}}
  motors-b3:  {run: operators.sensors.thrusters, on: boat-3, with: {port: "socket://127.0.0.1:6804"}}
  water-b3:   {run: operators.sensors.water,     on: boat-3,
               with: {ph_url: "socket://127.0.0.1:6810", do_url: "socket://127.0.0.1:6811", ec_url: "socket://127.0.0.1:6812",
                      rtd_url: "socket://127.0.0.1:6813", turbidity_url: "socket://127.0.0.1:6814"}}
  pilot-b3:   {run: operators.control.pilot_op,  on: boat-3}
  habitat-b3: {run: operators.habitat.habitat_op, on: [shore, boat-3], nice: 10, boat: b3}
  store-b3:   {run: operators.recorder.recorder_op, on: boat-3, nice: 10,
               with: {path: out/fleet-lake-b3.db, serve: true}}
