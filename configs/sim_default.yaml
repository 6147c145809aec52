# One simulated recording (egst_graph.config.SimConfig). `egst simulate WORLD --config THIS`;
# command-line flags (--duration, --seed, --conditions, --schedule) override what is here.
# Values below are the defaults; tests/test_simulate.py checks that they stay so.

world: paper-room     # see `egst simulate --help`; also floorplan:PATH:WIDTHxHEIGHT or a world .yaml
duration: 60.0        # simulated seconds
seed: 0               # world, trajectory and sensor noise all follow from it
conditions: []        # any of: smoke, glass, foam, metal, heat

heat:                 # the `heat` condition: a fire's plume of hot air at the ring's height
  core_temperature_c: 60.0  # C; ambient (ultrasonic.temperature_c) outside the halo
  core_radius: 1.0          # m
  halo_temperature_c: 35.0  # C
  halo_radius: 2.5          # m

robot:                # omnidirectional Mecanum base (Robomaster AI class)
  max_speed: 0.5      # m/s
  max_accel: 0.8      # m/s^2
  max_yaw_rate: 1.2   # rad/s
  max_yaw_accel: 2.5  # rad/s^2
  radius: 0.30        # footprint radius, m
  clearance: 0.15     # extra margin kept from walls and furniture, m
  startup_still_s: 5.0  # standing still at the start, where the gyro's bias shows alone, s

# The sensor sections keep their defaults (SPEC section 1) unless set here, e.g.:
# ultrasonic:
#   schedule: grouped        # sensors whose cones do not overlap fire together
#   temperature_c: 30.0      # the air is warmer than the sensor assumes (20 C)
#   crosstalk_prob: 0.05
#   ring: {n_sensors: 12, radius: 0.20, fov_deg: 65.0, min_range: 0.50, max_range: 5.00}
# lidar: {n_beams: 720, rate_hz: 10.0, min_range: 0.15, max_range: 12.0}
# mocap: {rate_hz: 50.0, position_noise: 0.001}
# wheel_odometry: {rate_hz: 50.0, radius_error: 0.01, strafe_slip: 0.075, slip_correlation_s: 1.0}  # zero the noise fields for ideal odometry
# imu: {rate_hz: 100.0, mount: [0.0, 0.0, 0.0], gyro_bias: 0.0058}           # rad/s, 1-sigma per run
