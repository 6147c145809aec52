# Back-end configuration of `egst map` / `egst live` (backend.mapper.MapperConfig).
# Every key, at its default: `egst map` without --config runs exactly this (tests/test_configs.py
# checks that the two stay equal and that no key is missing here).
# Every ingredient can be switched for the ablation; the CLI flags --backend, --no-scan-to-map,
# --echo/--no-echo, --anchor/--no-anchor, --no-loops and --fixed-cov override the matching keys here.

backend: graph            # none = the paper's plain composition of relative poses; graph = GTSAM pose graph
final_batch: true         # offline: batch Levenberg-Marquardt over the whole graph at the end
relinearize_threshold: 0.1  # iSAM2 (0.01: p95 13.1 instead of 9.5 ms per frame, incremental ATE 0.056 vs 0.062 m)
window: null              # frames kept in the pose graph (egst live: live.window, 1800); null = all

odometry:                 # the front end's relative poses, one between factor per frame
  sources: null           # [learned, wheel, imu]: which odometry the run uses; null = all the recording has
  covariance: learned     # learned = the pose head's covariance; fixed = fixed_sigmas
  fixed_sigmas: [0.06, 0.06, 0.035]   # x m, y m, yaw rad per frame
  inflation: [10.0, 10.0, 1.0]  # variance factors x, y, yaw on the learned covariance: chained NEES 12.7 at
                          # 30 frames, not 3 (issue 13; x10 on translation chosen on the held-out ablations)
  kernel: none            # none | huber | cauchy (cauchy: full learned + wheel + gyro 0.092 / 0.642 m, not kept)
  kernel_width: 2.0       # standard deviations
  gap_s: 1.0              # a longer gap between frames means the motion is unknown ...
  gap_sigmas: [0.5, 0.5, 0.5]         # ... and the covariance grows by this per second (m, m, rad)
  limits:                 # a relative pose faster than this is not believed (non-finite neither):
    max_speed: 2.0        # m/s     no motion instead, one sigma = the fastest motion in the frame period
    max_yaw_rate: 3.0     # rad/s

wheel:                    # wheel odometry (/odom) between frames: a between factor per frame
  relative_sigmas: [0.05, 0.05, 0.08]  # added per unit of motion (x, y per m, yaw per rad)
  heading_walk: 0.0008    # rad^2 per metre added to the yaw (CARMEN logs' median): chained yaw NEES 8.6 -> 2.3
  min_sigmas: [0.002, 0.002, 0.002]    # floor per frame: m, m, rad
  inflation: [1.0, 1.0, 1.0]           # variance factors x, y, yaw: chained NEES asks 10, 7, 39, which cost ATE
  max_gap_s: 0.5          # messages further apart: the motion is not known, the frame goes on without it

gyro:                     # the gyro's z rate (/imu) integrated between frames, its bias a variable
  bias_sigma: 0.0058      # rad/s prior 1-sigma (BMI088 zero-rate offset +-1 deg/s as 3 sigma)
  bias_walk: 1.0e-5       # rad/s/sqrt(s) (BMI088 bias stability 2 deg/h)
  bias_segment_s: 60.0    # one bias variable per minute, tied by the walk
  scale_sigma: 0.01       # scale error bound, fraction of the turn
  min_sigma: 0.001        # rad floor per frame
  max_gap_s: 0.1          # samples further apart: the turn is not known

scan_to_map:              # the generated scan registered on the local voxel map (kiss-icp)
  enabled: true
  beside_wheels: false    # frames with wheel odometry are not registered (README "Scan-to-map beside the wheels")
  method: kiss-icp        # kiss-icp | open3d-gicp (pip install 'egst-graph[open3d]'; needs libusb-1.0-0)
  min_confidence: 0.5     # beams below this confidence are not registered
  voxel_size: 0.10        # m
  points_per_voxel: 4
  radius: 7.0             # m of map kept around the robot: flat per-frame cost
  max_correspondence: 0.5 # m
  kernel: 0.05            # kiss-icp Geman-McClure scale
  max_iterations: 10      # ICP iterations of the alignment
  min_points: 30
  polish_iterations: 4     # point-to-line steps after the alignment (ATE 0.054 m vs 0.083 m with 1, +1 ms)
  min_sigma: 0.03         # m: floor on the residual spread
  cov_scale: 4.0          # scan points of one frame are not independent: inflate the covariance
  gate: 0.99              # chi-square acceptance probability against the odometry (3 dof)
  skip_recent: 2          # newest scans left out of the map a frame registers on (they share its window's readings)
  warmup_frames: 3

echo:                     # the 12 raw readings fitted to the map through the cone model
  enabled: false          # no measured gain over scan-to-map (README, back-end ablation), 7.8 ms per frame
  incidence_deg: 30.0     # a surface answers when its normal is within this of the ray
  sigma: 0.05             # m: reading noise plus map error
  huber: 2.0              # sigmas
  min_readings: 5
  iterations: 3           # Gauss-Newton steps
  max_step: [0.05, 0.03]  # trust region per step: m, rad (12 readings barely see yaw)
  candidates: 16          # nearest map points per cone kept for the steps
  margin: 0.3             # rad and m by which the candidate cone is wider than the true one
  cov_scale: 1.0
  gate: 0.99

anchor:                   # the last ring cycles' raw echoes on a forward-model map of the recent past (backend/anchor.py)
  enabled: false          # maps at true poses: 17 mm but 1.1-1.8 deg (worse than the start), NEES 30-60; a 10 s map solve 16 s (loaded)
  cycles: 3               # ring cycles (frames) in the multiscan, each reading at its own stamp
  map_frames: 30          # frames before the multiscan whose readings make the local map (10 s)
  min_map_frames: 10      # frames the map needs before the first fix
  rebuild_every: 3        # frames between map solves
  search_xy: 0.12         # m: half-width of the correlative search about the prediction ...
  search_yaw_deg: 4.5     # ... and in yaw
  step_xy: 0.04           # m: the coarse grid's step ...
  step_yaw_deg: 1.5       # ... and in yaw
  levels: 4               # finer grids after the coarse one, each half the step
  lever: 2.0              # m: a typical echo's range (a yaw step in metres, for a level's sigma)
  cov_step: [0.01, 0.004] # m, rad: step of the 5 x 5 x 5 grid the covariance is taken on
  temperature: 1.0        # log-likelihood divided by this for the covariance
  min_sigmas: [0.005, 0.002]  # m, rad: floor of the fix's 1-sigma
  min_readings: 12        # usable readings in the multiscan
  min_cells: 10           # occupied cells the map needs
  gate: 0.99              # chi-square acceptance probability against the odometry (3 dof)
  map:                    # the forward sensor model (backend/forward_map.py; its defaults)
    resolution: 0.05
    range_sigma: 0.01
    band: 3.0
    axis_detection: 0.9
    edge_ratio: 0.3
    orientations: 8
    specular_width_deg: 20.0
    diffuse: 0.1
    p_random: 0.1
    p_silent: 0.02
    prior: 0.1
    footprint: 0.2
    max_sweeps: 30

loops:                    # place recognition (polar descriptor) + registration, Cauchy loop factors
  enabled: true
  every: 3                # a keyframe every this many frames
  rings: 10               # polar descriptor: rings over the sensor range ...
  sectors: 60             # ... and sectors over 360 deg
  voxel_size: 0.10        # m: submaps kept one point per square (fractions measure wall length)
  min_separation: 90      # frames between a keyframe and its candidates
  search_radius: 4.0      # m around the current estimate; null = anywhere
  candidates: 3           # keyframes nearest in ring occupancy, scored by the full descriptor
  verify: 1               # best-scored candidates registered per keyframe (the costly step)
  max_descriptor_distance: 0.4
  min_inlier_fraction: 0.7
  max_rms: 0.08           # m
  min_coverage: 0.85      # share of the old submap (within range) that the new one also shows
  kernel_width: 2.0       # Cauchy, sigmas
  cov_scale: 3000.0       # registration claims ~5 mm, loops are off by ~0.2 m / 4 deg: NEES-calibrated
  rebuild_frames: 30      # recent frames re-inserted into the local map after a loop
  frozen_spacing: 0.5     # m: keyframes leaving a live window are kept one per square of this side ...
  frozen_keyframes: 2000  # ... and at most this many of them (the newest)
  cooldown: 30            # frames after an accepted loop before looking for the next

grid:                     # the occupancy map (SPEC section 3)
  resolution: 0.05        # m per cell (at least 0.01)
  max_extent: 200.0       # m: the grid grows to at most this width and height (max_extent / resolution <= 10000)
  min_confidence: 0.3     # beams below this are left out of the map
  max_range: 5.0          # m
  free_beyond: false      # a confident "nothing within range" beam clears up to max_range
  free_margin: 0.25       # m short of a hit where clearing stops (about twice the scan's range noise)
  hit_logodds: 0.5        # log-odds a confident hit adds to its cell: two hits make it occupied
  free_logodds: -0.1      # log-odds a confident beam adds to each cell it crosses (a hit weighs five, as in
                          # Cartographer's 2-D defaults; README "The map's log-odds")
  evidence: scans         # scans | echoes | both: what map.pgm is built from at the final estimate (README
                          # "Mapping evidence": paper-room 300001 F1 at the true poses 0.476 / 0.623 / 0.519, but
                          # full-fused 0.450 / 0.442 / 0.443 and real Intel full-fused 0.462 / 0.327: with pose error
                          # the sharp echo map loses, for a 16-40 s CPU solve)
  scan_weight: 1.0        # evidence both: the weight of the scans' log-odds in the forward map's prior (only 1 measured)
