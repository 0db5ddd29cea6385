# The Oboat: a round 0.8 m hull with three tangential rim thrusters (docs/boat.md).
# Body frame: x forward (bow), y starboard, metres from the hull centre; angles in
# degrees clockwise from the bow.
name: oboat-round

hull:
  mass_kg: 15.0
  diameter_m: 0.8
  inertia_kgm2: 1.2            # 0.5 m r^2 of a 0.8 m disc
  added_mass_surge_kg: 5.0
  added_mass_sway_kg: 5.0
  added_mass_yaw_kgm2: 0.1
  # Round hull: surge and sway drag alike (about 1.65 m/s with a pair at +/-10 N).
  damp_lin_surge_nspm: 2.0
  damp_quad_surge_ns2pm2: 5.0
  damp_lin_sway_nspm: 2.0
  damp_quad_sway_ns2pm2: 5.0
  damp_lin_yaw_nms: 2.0
  damp_quad_yaw_nms2: 3.0
  windage_area_m2: 0.2
  wind_drag_coeff: 1.0

# 120 deg symmetry on a 0.35 m mount radius: thruster i pushes at 30 + 120 i deg and
# sits 90 deg behind that on the rim (at -60 + 120 i deg), so each alone gives a yaw
# moment of +0.35 m * T. Pair (0, 1) pushes along the bow with opposite thrusts.
thrusters:
  - {x_m: 0.175, y_m: -0.3031088913245535, angle_deg: 30.0, max_thrust_n: 20.0, min_thrust_n: -10.0}
  - {x_m: 0.175, y_m: 0.3031088913245535, angle_deg: 150.0, max_thrust_n: 20.0, min_thrust_n: -10.0}
  - {x_m: -0.35, y_m: 0.0, angle_deg: 270.0, max_thrust_n: 20.0, min_thrust_n: -10.0}

power:
  coeff_w_per_n15: 1.1         # per thruster: 1.1 |T|^1.5 W
  reverse_factor: 1.3
  hotel_load_w: 6.0

# A 4S lithium pack of about 17 Ah (14.8 V nominal): the energy for the demo survey's
# two stages with the planner's 20 % reserve (docs/boat.md).
battery:
  capacity_wh: 250.0
  cells: 4                     # 4S lithium
  resistance_ohm: 0.05

# Where the sensors are mounted: the GPS antenna on the mast at the hull centre, the
# sounder's transducer through the hull beside it, 0.1 m below the waterline.
sensors:
  gps_antenna: {x_m: 0.0, y_m: 0.0}
  sounder: {x_m: 0.0, y_m: 0.0, depth_m: 0.1}
