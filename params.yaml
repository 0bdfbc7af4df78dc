# One section per stage; loaded into the frozen dataclasses of garmage/config.py (unknown keys fail).
# dvc.yaml pins the exact keys each stage depends on.

ingest:
  source: garmentcode            # garmageset | garmentcode | glb
  input: garmage/data/garmentcode  # embedded GarmentCode sample patterns (MIT); the procedural corpus replaces it
  edge_spacing: 0.01             # m between GarmentCode edge points (paper's particle distance: 0.006)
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
