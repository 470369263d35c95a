# a2s-register (a2s_slam.pipeline.RegisterConfig): every key with its default; see docs/registration.md
walkthrough: null
odometry:
  use_device_poses: true
  target_points: 15000
  min_range: 0.1
  max_range: 5.0
  voxel_size: 0.05
  max_points_per_voxel: 20
  initial_threshold: 0.1
  min_motion: 0.01
  max_iterations: 10
  threads: 2
  keyframe_translation: 0.15
  keyframe_rotation_deg: 10.0
  keyframe_min_overlap: 0.7
  keyframe_overlap_voxel: 0.1
  point_sigma: 0.02
  effective_points: 3.0
  information: point
  refine_edges: true
  refine_voxels:
  - 0.02
  - 0.01
  refine_method: point_to_plane  # or generalized
  device_effective_points: 300.0
features:
  backend: xfeat
  max_keypoints: 1024
  width: 320
  detection_threshold: 0.05
  torch_threads: 1
loops:
  proposer_stride: 2
  retrieval_top_k: 3
  retrieval_top_k_same_video: 1
  min_similarity: 0.8
  proximity_radius: 0.5
  proximity_angle_deg: 45.0
  proximity_top_k: 2
  min_frame_gap: 30
  min_cossim: 0.82
  min_matches: 40
  pnp_reprojection_px: 4.0
  min_pnp_inliers: 30
  pnp_seed: 0
  icp_voxel: 0.04
  icp_max_distance: 0.08
  icp_iterations: 20
  icp_refine_voxels:
  - 0.015
  icp_refine_method: generalized  # or point_to_plane (at 0.02 then 0.01: the default until 2026-12-24)
  icp_refine_tolerance: 1.0e-04  # Open3D's default 1e-6 until 2026-12-24
  min_icp_fitness: 0.5
  max_icp_rmse: 0.04
  max_icp_correction: 0.25
  max_icp_correction_deg: 20.0
  point_sigma: 0.02
  effective_points: 100.0
  information: point
  placement_tolerance_m: 0.15
  placement_tolerance_deg: 5.0
  min_placement_support: 2
  placement_baseline_m: 0.3
  placement_turn_deg: 30.0
featuremetric:
  enabled: false
  width: 640
  backend: xfeat  # or dinov2, from dinov2_checkpoint (null: the torch hub cache's dinov2_vits14_pretrain.pth)
  dinov2_checkpoint: null
  torch_threads: 1
  max_points: 3000
  min_depth: 0.1
  max_depth: 5.0
  iterations: 50
  cauchy_scale: 0.5
  lm_lambda: 0.001
  tolerance: 1.0e-06
  border: 4.0
  effective_points: 0.1
localizer:
  enabled: false
  model: coordinates
  backend: xfeat  # or dinov2, as for featuremetric
  dinov2_checkpoint: null
  width: 256
  max_frames: 300
  renders: 1000
  calibration_renders: 50
  near_keyframes: 0.7
  position_sigma: 0.5
  elevation_deg: 45.0
  azimuth_deg: 180.0
  roll_deg: 30.0
  min_coverage: 0.7
  min_median_depth: 0.4
  tsdf_voxel: 0.02
  max_tsdf_resolution: 320
  tsdf_frames: 150
  max_depth: 5.0
  copies: 2
  cell_dropout: 0.2
  head_width: 128
  epochs: 20
  batch_size: 32
  train_window: [16, 24]  # coordinates model: each step trains on a random window of this many cells
  lr: 0.004
  weight_decay: 0.0001
  pnp_reprojection_px: 10.0
  min_pnp_inliers: 30
  use_depth: true
  rigid_inlier_m: 0.1
  seed: 0
  precision: auto  # bfloat16 training where the CPU has bf16 instructions, else float32
  torch_threads: 2
  prior_sigma_floor_m: 0.05
  prior_sigma_floor_deg: 2.0

graph:
  gnc: true
  loss: tls
  inlier_chi2_prob: 0.99
  estimate_scale: true
  min_scale: 0.0
  gnc_rescale: false
  robust_kernel: cauchy
  robust_k: 4.1
  least_squares_start: false
  # seeding GNC from loops a consistent neighbour vouches for (docs/graph.md); off: on 7-Scenes its
  # ATE was 4.3 cm against 3.8 cm; on the g2o benchmarks it meets more goals (BENCHMARKS.md)
  consistency: false
  consistency_window: 2
  consistency_k: 30.0
  consistency_z: 2.326  # the log-normal pair bound; null: consistency_k times the median (docs/graph.md)
  chordal_start: true
  supported_threshold: 100.0
  widen_min_neighbours: 2
  reject_weight: 0.5
  max_iterations: 100
  gnc_max_iterations: 30
  gnc_cost_tol: 0.0001
  gnc_scheduler: superlinear
  gnc_mu_step: 1.4
  gnc_inner_iterations: 30
  gnc_inner_tol: 0.001
  relative_error_tol: 1.0e-05
  anchor_sigma: 1.0e-06
floor:
  enabled: true
  voxel: 0.05
  distance: 0.02
  max_tilt_deg: 30.0
  min_fraction: 0.03
  max_planes: 6
  floor_band: 0.25
  refine_distance: 0.03
  refine_iterations: 3
