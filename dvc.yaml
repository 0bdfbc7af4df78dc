stages:
  ingest:
    cmd: garmage stage ingest
    deps:
      - garmage/data/garmentcode
      - garmage/data/avatar
      - garmage/synthetic
      - garmage/io
      - garmage/garment.py
      - garmage/mesh.py
      - garmage/stages/ingest.py
    params:
      - ingest.source
      - ingest.n
      - ingest.seed
      - ingest.particle_distance
      - ingest.input
      - ingest.edge_spacing
      - ingest.min_angle
      - ingest.max_panels
    outs:
      - data/garments
  rasterize:
    cmd: garmage stage rasterize
    deps:
      - data/garments
      - garmage/garmage_image.py
      - garmage/modalities
      - garmage/shards.py
      - garmage/stages/rasterize.py
    params:
      - rasterize
    outs:
      - data/garmages
  train_vae:
    cmd: garmage stage train_vae
    deps:
      - data/garmages
      - models/vae.py
      - models/train.py
      - garmage/stages/train_vae.py
    params:
      - train_vae
    outs:
      - checkpoints/vae
  encode:
    cmd: garmage stage encode
    deps:
      - checkpoints/vae
      - data/garmages
      - garmage/stages/train_vae.py
    params:
      - encode
    outs:
      - data/tokens
