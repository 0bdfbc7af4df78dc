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
