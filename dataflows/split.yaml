# Boat and shore on two real machines, joined by a radio link (Wi-Fi / long-range
# bridge). See docs/deployment.md for the steps.
#
#   shore laptop  192.168.1.10   oboat run dataflows/split.yaml --host shore
#   boat computer 192.168.1.20   oboat run dataflows/split.yaml --host boat-1
#
# Certificates (once, on the shore laptop; copy ca.pem and boat-1.* to the boat):
#   oboat certs --dataflow dataflows/split.yaml --ip 192.168.1.10 --ip 192.168.1.20 --out dataflows/certs
# Change every password below before the first mission.
#
# The boat runs its own router: its drivers, pilot, recorder and the standby planner
# and habitat model keep talking to each other while the link is down; the planner and
# habitat take over on the boat when the shore's liveliness tokens vanish (Zenoh lease),
# and the shore's recorder fetches every sample it missed from the boat's when the
# link returns (catch-up; 0 lost, 0 duplicated).
mission:
  name: lake-survey
  seed: 7
  # The survey area: a GeoJSON path relative to where `oboat run` starts (here the repo root).
  area: dataflows/farm-lake.geojson
  boat: boats/oboat-round.yaml   # hull, thrusters, power, battery, sensor mounts (docs/boat.md)
  clock: utc
  report: {store: out/lake-survey.db, out: out/report}

hosts:
  shore:
    listen: ["tls/0.0.0.0:7447"]
    tls: {ca: certs/ca.pem, cert: certs/shore.pem, key: certs/shore.key}
    auth: {user: shore, password: change-me-shore}
    users: {shore: change-me-shore, boat1: change-me-boat1}
    shore_users: [shore]
  boat-1:
    boat: b1
    # Only the boat's own operators use this router (loopback); it joins the shore's.
    listen: ["tls/127.0.0.1:7447"]
    connect: ["tls/192.168.1.10:7447"]
    tls: {ca: certs/ca.pem, cert: certs/boat-1.pem, key: certs/boat-1.key}
    auth: {user: boat1, password: change-me-boat1}
    # Its operators log in to it with the boat's own credentials; a router
    # sends its credentials to the shore only when it checks users itself.
    users: {boat1: change-me-boat1}

operators:
  # Boat: drivers on the real serial devices (adapt the paths to the boat's wiring).
  gps:      {run: operators.sensors.gps,       on: boat-1, with: {port: /dev/ttyUSB0, baud: 4800}}
  heading:  {run: operators.sensors.heading,   on: boat-1, with: {port: /dev/ttyUSB1}}
  sonar:    {run: operators.sensors.sonar,     on: boat-1, with: {port: /dev/ttyUSB2}}
  motors:   {run: operators.sensors.thrusters, on: boat-1, with: {port: /dev/ttyACM0}}
  water:    {run: operators.sensors.water,     on: boat-1,
             with: {ph_url: /dev/ttyUSB3, do_url: /dev/ttyUSB4, ec_url: /dev/ttyUSB5,
                    rtd_url: /dev/ttyUSB6, turbidity_url: /dev/ttyUSB7}}
  pilot:    {run: operators.control.pilot_op,  on: boat-1}

  # Planner and habitat model: active on shore, standby on the boat.
  planner:  {run: operators.planner.planner_op, on: [shore, boat-1], nice: 10}
  habitat:  {run: operators.habitat.habitat_op, on: [shore, boat-1], nice: 10}

  # Every sample is kept on the boat; the shore's store catches up from it after a cut.
  store-boat:  {run: operators.recorder.recorder_op, on: boat-1, nice: 10,
                with: {path: out/lake-survey-boat.db, serve: true}}
  store-shore: {run: operators.recorder.recorder_op, on: shore, nice: 10,
                with: {path: out/lake-survey.db, catch_up_from: store-boat, catch_up_period_s: 5.0}}
