# A real boat on a real lake: serial sensors on the boat's computer, planner and
# model on the shore laptop (standby on the boat), over a radio link with TLS.
#   shore:  oboat run dataflows/field.yaml --host shore
#   boat:   oboat run dataflows/field.yaml --host boat-1
# Wiring, udev names and certificates: docs/deployment.md and docs/sensors.md.
mission:
  name: farm-survey
  seed: 1
  # The survey area, for every operator that needs it (pilot's geofence and dock, planner,
  # viewer, report): the farm's lake as GeoJSON (polygon, islands as holes, dock point),
  # relative to the directory oboat runs in (docs/dataflow.md, mission.area).
  area: dataflows/farm-lake.geojson
  boat: boats/oboat-round.yaml   # hull, thrusters, power, battery, sensor mounts (docs/boat.md)
  clock: utc            # field time: UTC from the computers' clocks (keep them on NTP/GPS time)
  end_when_done: true
  report: {store: out/farm-survey.db, out: out/report}

hosts:
  shore:
    listen: ["tls/0.0.0.0:7447"]
    tls: {ca: ../certs/ca.pem, cert: ../certs/shore.pem, key: ../certs/shore.key}
    auth: {user: shore, password: change-me-shore}
    users: {shore: change-me-shore, boat1: change-me-boat}
    shore_users: [shore]
  boat-1:
    boat: b1
    # The boat runs its own router: its operators keep talking when the radio drops.
    listen: ["tcp/127.0.0.1:7448"]
    connect: ["tls/192.168.8.10:7447"]      # the shore laptop on the radio network
    tls: {ca: ../certs/ca.pem, cert: ../certs/boat-1.pem, key: ../certs/boat-1.key}
    auth: {user: boat1, password: change-me-boat}

operators:
  # Sensors: USB-serial adapters with stable udev names (docs/sensors.md).
  gps:      {run: operators.sensors.gps,       on: boat-1, with: {port: /dev/oboat-gps, baud: 4800}}
  heading:  {run: operators.sensors.heading,   on: boat-1, with: {port: /dev/oboat-compass, baud: 4800}}
  sonar:    {run: operators.sensors.sonar,     on: boat-1, with: {port: /dev/oboat-sonar, baud: 4800}}
  motors:   {run: operators.sensors.thrusters, on: boat-1,
             with: {port: /dev/oboat-motors, baud: 115200}}
  water:    {run: operators.sensors.water,     on: boat-1,
             with: {ph_url: /dev/oboat-ph, do_url: /dev/oboat-do, ec_url: /dev/oboat-ec,
                    rtd_url: /dev/oboat-rtd, turbidity_url: /dev/oboat-turbidity,
                    ezo_baud: 9600, turbidity_baud: 4800, turbidity_address: 1, period_s: 2.0}}
  # Operator file paths are relative to the directory oboat runs in, TLS paths to this file.
  pilot:    {run: operators.control.pilot_op,  on: boat-1}
  planner:  {run: operators.planner.planner_op, on: [shore, boat-1], nice: 10,
             with: {spacing_m: 20.0, k: 5, threshold: 0.5}}
  habitat:  {run: operators.habitat.habitat_op, on: [shore, boat-1], nice: 10}
  store-boat:  {run: operators.recorder.recorder_op, on: boat-1, nice: 10, with: {path: out/farm-survey-boat.db}}
  store-shore: {run: operators.recorder.recorder_op, on: shore, nice: 10,  with: {path: out/farm-survey.db}}
  viz:         {run: operators.viz.viz_op, on: shore, nice: 10, with: {save: out/farm-survey.rrd}}
