ingest:
  source: synthetic
  n: 600
  seed: 0
  particle_distance: 0.0
  input: garmage/data/garmentcode
  edge_spacing: 0.01
  min_angle: 25.0
  max_panels: 32
  workers: 0
  max_file_mb: 1024.0
  max_coordinate_m: 100.0
  max_failure_fraction: 0.25
tracking:
  experiment: garmagenet
  uri: ''
schedule:
  name: nightly
  cron: 0 3 * * *
  timezone: UTC
rasterize:
  resolution: 64
  supersample: 4
  alpha: coverage
  boundary_spacing: 0.01
  boundary_tol_px: 2.0
  point_cloud_points: 2048
  point_cloud_inner_density: 0.25
  point_cloud_views: 10
  sketch_views: 4
  sketch_size: 256
  sketch_fov: 40.0
  shard_size: 32
  compress_level: 0
  image_dtype: float32
  previews: 4
  roundtrip_checks: 4
  seed: 0
  workers: 0
  max_failure_fraction: 0.25
train_vae:
  size: cpu
  mask_prob: 0.25
  mirror_prob: 0.0
  kl_weight: 1.0e-06
  val_panels: 512
  threads: 0
  device: cpu
  train:
    steps: 2500
    batch_size: 32
    lr: 0.002
    weight_decay: 1.0e-05
    grad_clip: 5.0
    warmup_steps: 200
    precision: auto
    seed: 0
    log_every: 10
    checkpoint_every: 250
    max_seconds: 2400.0
    progress: false
encode:
  max_panels: 32
  threads: 0
  device: cpu
train_jigsaw:
  size: cpu
  features: both
  max_points: 1000
  train_kinds:
  - clean
  - roundtrip
  augment: true
  val_garments: 12
  test_garments: 20
  spacing: 0.01
  smooth_px: 2
  transfer_max_px: 3.0
  tol: 0.01
  cls_threshold: 0.5
  match_method: hungarian
  min_prob: 0.1
  max_length: 0.12
  min_pair_points: -1
  min_pair_grid:
  - 0
  - 2
  - 4
  - 6
  - 8
  - 10
  - 12
  - 16
  - 20
  - 24
  seam_refine: -1
  baseline_grid:
  - 0.002
  - 0.004
  - 0.006
  - 0.008
  - 0.01
  - 0.015
  - 0.02
  - 0.03
  - 0.05
  - 0.08
  - 0.12
  threads: 0
  device: cpu
  train:
    steps: 400
    batch_size: 2
    lr: 0.001
    weight_decay: 1.0e-05
    grad_clip: 1.0
    warmup_steps: 30
    min_lr_ratio: 0.02
    precision: auto
    seed: 0
    log_every: 5
    val_every: 50
    max_seconds: 900.0
    progress: false
    checkpoint_every: 100
embed_text:
  encoder: minilm
  max_tokens: 64
  variants: 8
  drop_prob: 0.2
  drop_prob_max: 0.8
  seed: 0
  threads: 0
  device: cpu
train_sketch:
  encoder: trained
  dinov2_weights: ''
  size: 128
  widths:
  - 16
  - 32
  - 64
  - 128
  dim: 128
  grid: 8
  token_grid: 4
  flip: true
  threads: 0
  device: cpu
  train:
    steps: 600
    batch_size: 32
    lr: 0.002
    weight_decay: 0.0001
    grad_clip: 1.0
    warmup_steps: 20
    ema_decay: 0.99
    precision: auto
    seed: 0
    log_every: 10
    max_seconds: 600.0
    progress: false
train_points:
  n_points: 512
  variants: 4
  mirror: true
  sa1_centres: 128
  sa1_k: 16
  sa2_centres: 32
  sa2_k: 16
  dim: 128
  threads: 0
  device: cpu
  train:
    steps: 500
    batch_size: 16
    lr: 0.002
    weight_decay: 0.0001
    grad_clip: 1.0
    warmup_steps: 20
    ema_decay: 0.99
    precision: auto
    seed: 0
    log_every: 10
    max_seconds: 600.0
    progress: false
train_dit:
  size: cpu
  prediction: sample
  loss_weighting: uniform
  snr_gamma: 5.0
  geometry_weight: 7.0
  cond_drop: 0.1
  val_garments: 0
  conditions:
  - text
  - sketch
  - points
  condition_drop: 0.5
  text_drop: 0.1
  threads: 0
  device: cpu
  train:
    steps: 1600
    batch_size: 32
    lr: 0.002
    weight_decay: 0.0
    grad_clip: 1.0
    warmup_steps: 80
    ema_decay: 0.999
    val_every: 400
    precision: auto
    seed: 0
    log_every: 10
    max_seconds: 3000.0
    progress: false
    checkpoint_every: 400
generate:
  prompts:
  - dress, a-line, mini length, sleeveless
  - dress, sheath, maxi length, long sleeves
  - dress, fit-and-flare, knee length, short puff sleeves
  - top, loose, hip length, long sleeves
  - top, fitted, cropped, sleeveless
  - skirt, a-line, mini length
  - skirt, pencil, midi length
  - pants, straight, full length
  - pants, wide, shorts
  - jacket, regular, hip length, long sleeves, zip front
  samples: 2
  seed: 0
  steps: 50
  guidance: 2.0
  sampler: ddim
  particle_distance: 0.01
  min_angle: 25.0
  formats:
  - obj
  - glb
  - json
  - npz
  - png
  threads: 0
  device: cpu
evaluate:
  points: 2000
  grid: 28
  nn_points: 256
  repeats: 3
  steps: 25
  guidance: 2.0
  cond_samples: 4
  min_reference: 64
  condition_garments: 20
  pattern_garments: 16
  garment_samples: 6
  particle_distance: 0.01
  iou_resolution: 256
  chamfer_samples: 5000
  stitch_tol: 0.01
  stitch_tol_3d: 0.03
  seed: 0
  threads: 0
  device: cpu
simulate:
  split: test
  max_garments: 4
  max_seconds: 600.0
  particle_distance: 0.03
  min_angle: 25.0
  inits:
  - garmage
  - rigid
  clearance: 0.02
  resolve_clearance: 0.005
  max_generated: 20
  previews: 2
  solver:
    frames: 30
    substeps: 5
    iterations: 4
    linear_iterations: 10
    density: 0.3
    contact_ke: 1000.0
    contact_mu: 0.2
  thresholds:
    penetration_eps: 0.01
    max_seam_gap_mm: 10.0
    max_seam_stretch: 1.5
    max_drop: 0.05
    support_frac: 0.1
    max_self_intersection_frac: 0.02
    max_escape: 1.0
