# The paper's profile (GPU): only what it changes from params.yaml, at the paper's settings (§4.2.1,
# PAPER_NOTES.md). Use it with  garmage stage NAME --params profiles/paper.yaml  or, for dvc repro,
#   garmage params profiles/paper.yaml > params.yaml && dvc repro
# For the real data set  ingest.source: garmageset  and  ingest.input: <GarmageSet folder>.
extends: ../params.yaml

ingest:
  n: 1000                        # synthetic: garments (~10 k panels at 256²)
  particle_distance: 0.006       # synthetic mesh resolution, m (paper: 6 mm)
  edge_spacing: 0.006            # m between GarmentCode edge points (paper's particle distance)

rasterize:
  resolution: 256                # paper
  sketch_views: 24               # paper: 24 views around a circle

train_vae:
  size: paper                    # the authors' AutoencoderKL layout
  device: auto                   # cuda when torch sees a GPU
  train:
    epochs: 200                  # paper
    batch_size: 256              # paper
    lr: 0.0005                   # paper
    warmup_steps: 500
    max_seconds: 0.0             # no clock guard on a GPU run of 200 epochs
    progress: true

encode:
  device: auto

# Rung 2 of the compute ladder (docs/ladder.md): the models at the paper's / release's sizes. Not run here
# (no GPU was lent to this work); its cost is estimated in docs/ladder.md from measured throughput.
train_jigsaw:
  size: release                  # the authors' sizes (6.4 M parameters)
  max_points: 2500               # release: 2,500 boundary points per garment
  test_garments: 0
  device: auto
  train:
    steps: 50000                 # ~200 epochs of ~1,000 garments x 2 kinds at batch 6 (release: 200 epochs)
    batch_size: 6
    warmup_steps: 500
    max_seconds: 0.0
    progress: true

train_dit:
  size: release                  # 768 wide, 12 deep, 12 heads (160 M parameters)
  prediction: epsilon            # paper / release
  device: auto
  train:
    steps: 200000
    batch_size: 64
    lr: 0.0005                   # release: AdamW 5e-4
    warmup_steps: 2000
    max_seconds: 0.0
    progress: true

generate:
  steps: 100                     # release: 100 sampling steps
  device: auto

evaluate:
  steps: 100
  device: auto
