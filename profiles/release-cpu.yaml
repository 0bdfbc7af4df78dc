# Rung 1 of the compute ladder (docs/ladder.md): the profile whose trained models are shipped in release/.
# Only what it changes from params.yaml. Budget: <= 100 min wall for `dvc repro` on 2 idle CPU cores
# (AVX2, fp32; bf16 machines are faster), resumable after a kill (dvc repro skips finished stages, the
# training loops resume from .state/train/<stage>). Run it with
#   garmage params profiles/release-cpu.yaml > params.yaml && dvc repro
# What it buys over rung 0: 3x the corpus, 2-3x the training steps of every model; sizes unchanged (the
# release DiT / Jigsaw sizes lose at equal CPU time, measured in docs/). Clock guards sit at ~2x the
# expected time, so on a loaded machine the steps still bind and the same params give the same bytes.
extends: ../params.yaml

ingest:
  n: 600                         # ~4 min; val + test = ~120 reference garments for evaluate (rung 0: 41)

train_vae:
  train:
    steps: 2500                  # ~13 min on 2 AVX2 cores (rung 0: 1000)
    warmup_steps: 200
    checkpoint_every: 250
    max_seconds: 2400.0

train_jigsaw:
  test_garments: 20              # rung 0: 10
  train:
    steps: 400                   # rung 0: 200 (~10 s/step measured here beside the DiT chain: the clock binds)
    warmup_steps: 30
    val_every: 50
    checkpoint_every: 100
    max_seconds: 900.0           # per call: this run resumed at step 100 and trained 900 s more

train_sketch:
  train:
    steps: 600                   # rung 0: 250
    max_seconds: 600.0

train_points:
  train:
    steps: 500                   # rung 0: 200
    max_seconds: 600.0

train_dit:
  train:
    steps: 1600                  # rung 0: 1300. Measured here: ~1 step/s with 600 garments' sketch and point
    warmup_steps: 80             # tokens beside other jobs (rung 0: ~5.7 steps/s), so 4000 did not fit
    val_every: 400
    checkpoint_every: 400
    max_seconds: 3000.0

simulate:
  max_generated: 20              # SSR of >= 20 generated garments (the generate stage's 10 prompts x 2)
  max_seconds: 600.0
