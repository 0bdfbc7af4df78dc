# The paper's profile (GPU): the same sections as params.yaml at the paper's settings (§4.2.1, PAPER_NOTES.md).
# Use it with  cp profiles/paper.yaml params.yaml && dvc repro   or  garmage stage NAME --params profiles/paper.yaml.
# For the real data set  ingest.source: garmageset  and  ingest.input: <GarmageSet folder>.

ingest:
  source: synthetic              # synthetic (procedural corpus, the embedded default) | garmageset | garmentcode | glb
  n: 1000                        # synthetic: garments (~10 k panels = 10 GB of 256² fp32 images in RAM)
  seed: 0                        # synthetic corpus + stratified split
  particle_distance: 0.006       # synthetic mesh resolution, m (paper: 6 mm)
  input: garmage/data/garmentcode  # for the file sources: embedded GarmentCode sample patterns (MIT)
  edge_spacing: 0.006            # m between GarmentCode edge points (paper's particle distance)
  min_angle: 25.0                # degrees, constrained Delaunay quality bound
  max_panels: 32
  workers: 0                     # 0 = one process per core

tracking:
  experiment: garmagenet
  uri: ""                        # empty: $MLFLOW_TRACKING_URI or sqlite:///.state/mlflow/mlflow.db

schedule:
  name: nightly
  cron: "0 3 * * *"
  timezone: UTC

rasterize:
  resolution: 256                # paper
  supersample: 4                 # rasterize at resolution*supersample, sparse-pool down (paper: 1024 -> 256)
  alpha: coverage                # coverage (alpha = covered pixel fraction) | binary (release)
  boundary_spacing: 0.01         # m between resampled boundary points (Jigsaw inputs)
  boundary_tol_px: 2.0
  point_cloud_points: 2048
  point_cloud_inner_density: 0.25
  point_cloud_views: 10
  sketch_views: 24               # paper: 24 views around a circle
  sketch_size: 256
  sketch_fov: 40.0
  shard_size: 32
  compress_level: 0
  image_dtype: float32
  previews: 4
  roundtrip_checks: 4
  seed: 0
  workers: 0

train_vae:
  size: paper                    # the authors' AutoencoderKL layout
  steps: 1                       # unused: epochs > 0
  epochs: 200                    # paper
  batch_size: 256                # paper
  lr: 0.0005
  weight_decay: 0.00001
  grad_clip: 5.0
  warmup_steps: 500
  precision: bf16
  mask_prob: 0.25                # paper: geometry channels masked with p = 0.25
  mirror_prob: 0.0               # paper: no augmentation
  kl_weight: 0.000001            # paper: MSE + 1e-6 KL
  seed: 0
  max_seconds: 0.0               # no wall-clock cap
  time_schedule: false
  val_panels: 512
  threads: 0
  progress: true
  device: auto                   # cuda when torch sees a GPU

encode:
  max_panels: 32
  threads: 0
  device: auto
