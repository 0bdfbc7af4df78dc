stages:
  ingest:
    cmd: garmage ingest --out data/garments
    deps:
      - garmage/data/garmentcode
      - garmage/io
      - garmage/garment.py
      - garmage/mesh.py
      - garmage/stages/ingest.py
    params:
      - ingest.source
      - ingest.input
      - ingest.edge_spacing
      - ingest.min_angle
      - ingest.max_panels
    outs:
      - data/garments
