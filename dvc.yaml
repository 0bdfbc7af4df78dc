# GENERATED from stages/registry.py by `garmage dag --write`; do not edit by hand
# (`garmage dag --check` fails when this file and the registry differ).
stages:
  ingest:
    cmd: garmage stage ingest
    deps:
    - ${ingest.input}
    - garmage/data/avatar
    - garmage/__init__.py
    - garmage/config.py
    - garmage/curves.py
    - garmage/garment.py
    - garmage/io/__init__.py
    - garmage/io/atomic.py
    - garmage/io/garmageset.py
    - garmage/io/garmentcode.py
    - garmage/io/glb.py
    - garmage/io/obj.py
    - garmage/io/safe.py
    - garmage/io/sidecar.py
    - garmage/labels.py
    - garmage/mesh.py
    - garmage/split.py
    - garmage/synthetic/__init__.py
    - garmage/synthetic/body.py
    - garmage/synthetic/checks.py
    - garmage/synthetic/design.py
    - garmage/synthetic/drafting.py
    - garmage/synthetic/extras.py
    - garmage/synthetic/flatten.py
    - garmage/synthetic/garments.py
    - garmage/synthetic/panels.py
    - garmage/synthetic/shapes.py
    - garmage/synthetic/surfaces.py
    - garmage/triangulate.py
    - stages/__init__.py
    - stages/common.py
    - stages/ingest.py
    params:
    - ingest.source
    - ingest.input
    - ingest.edge_spacing
    - ingest.min_angle
    - ingest.max_panels
    - ingest.n
    - ingest.seed
    - ingest.particle_distance
    - ingest.max_file_mb
    - ingest.max_coordinate_m
    - ingest.max_failure_fraction
    outs:
    - data/garments
  rasterize:
    cmd: garmage stage rasterize
    deps:
    - data/garments
    - garmage/__init__.py
    - garmage/config.py
    - garmage/curves.py
    - garmage/decode.py
    - garmage/frames.py
    - garmage/garmage_image.py
    - garmage/garment.py
    - garmage/io/__init__.py
    - garmage/io/atomic.py
    - garmage/io/garmageset.py
    - garmage/io/garmentcode.py
    - garmage/io/glb.py
    - garmage/io/obj.py
    - garmage/io/safe.py
    - garmage/io/sidecar.py
    - garmage/labels.py
    - garmage/mesh.py
    - garmage/metrics.py
    - garmage/modalities/__init__.py
    - garmage/modalities/boundary.py
    - garmage/modalities/pointcloud.py
    - garmage/modalities/preview.py
    - garmage/modalities/sketch.py
    - garmage/raster_kernels.py
    - garmage/rasterize.py
    - garmage/shards.py
    - garmage/stitch_codec.py
    - garmage/triangulate.py
    - stages/__init__.py
    - stages/common.py
    - stages/rasterize.py
    params:
    - rasterize.resolution
    - rasterize.supersample
    - rasterize.alpha
    - rasterize.boundary_spacing
    - rasterize.boundary_tol_px
    - rasterize.point_cloud_points
    - rasterize.point_cloud_inner_density
    - rasterize.point_cloud_views
    - rasterize.sketch_views
    - rasterize.sketch_size
    - rasterize.sketch_fov
    - rasterize.shard_size
    - rasterize.compress_level
    - rasterize.image_dtype
    - rasterize.previews
    - rasterize.roundtrip_checks
    - rasterize.seed
    - rasterize.max_failure_fraction
    outs:
    - data/garmages
  train_vae:
    cmd: garmage stage train_vae
    deps:
    - data/garmages
    - garmage/__init__.py
    - garmage/config.py
    - garmage/curves.py
    - garmage/decode.py
    - garmage/frames.py
    - garmage/garmage_image.py
    - garmage/garment.py
    - garmage/io/__init__.py
    - garmage/io/atomic.py
    - garmage/io/garmageset.py
    - garmage/io/garmentcode.py
    - garmage/io/glb.py
    - garmage/io/obj.py
    - garmage/io/safe.py
    - garmage/io/sidecar.py
    - garmage/labels.py
    - garmage/mesh.py
    - garmage/metrics.py
    - garmage/modalities/__init__.py
    - garmage/modalities/boundary.py
    - garmage/modalities/pointcloud.py
    - garmage/modalities/preview.py
    - garmage/modalities/sketch.py
    - garmage/shards.py
    - garmage/stitch_codec.py
    - garmage/triangulate.py
    - models/__init__.py
    - models/data.py
    - models/train.py
    - models/vae.py
    - stages/__init__.py
    - stages/common.py
    - stages/train_vae.py
    params:
    - train_vae.size
    - train_vae.mask_prob
    - train_vae.mirror_prob
    - train_vae.kl_weight
    - train_vae.val_panels
    - train_vae.train.steps
    - train_vae.train.batch_size
    - train_vae.train.lr
    - train_vae.train.weight_decay
    - train_vae.train.grad_clip
    - train_vae.train.warmup_steps
    - train_vae.train.seed
    - train_vae.train.precision
    - train_vae.train.log_every
    - train_vae.train.max_seconds
    outs:
    - checkpoints/vae
  encode:
    cmd: garmage stage encode
    deps:
    - checkpoints/vae
    - data/garmages
    - garmage/__init__.py
    - garmage/config.py
    - garmage/curves.py
    - garmage/decode.py
    - garmage/frames.py
    - garmage/garmage_image.py
    - garmage/garment.py
    - garmage/io/__init__.py
    - garmage/io/atomic.py
    - garmage/io/garmageset.py
    - garmage/io/garmentcode.py
    - garmage/io/glb.py
    - garmage/io/obj.py
    - garmage/io/safe.py
    - garmage/io/sidecar.py
    - garmage/labels.py
    - garmage/mesh.py
    - garmage/metrics.py
    - garmage/modalities/__init__.py
    - garmage/modalities/boundary.py
    - garmage/modalities/pointcloud.py
    - garmage/modalities/preview.py
    - garmage/modalities/sketch.py
    - garmage/shards.py
    - garmage/stitch_codec.py
    - garmage/triangulate.py
    - models/__init__.py
    - models/data.py
    - models/train.py
    - models/vae.py
    - stages/__init__.py
    - stages/common.py
    - stages/encode.py
    - stages/train_vae.py
    params:
    - encode.max_panels
    outs:
    - data/tokens
  train_jigsaw:
    cmd: garmage stage train_jigsaw
    deps:
    - data/garmages
    - checkpoints/vae
    - garmage/__init__.py
    - garmage/config.py
    - garmage/curves.py
    - garmage/decode.py
    - garmage/frames.py
    - garmage/garmage_image.py
    - garmage/garment.py
    - garmage/io/__init__.py
    - garmage/io/atomic.py
    - garmage/io/garmageset.py
    - garmage/io/garmentcode.py
    - garmage/io/glb.py
    - garmage/io/obj.py
    - garmage/io/safe.py
    - garmage/io/sidecar.py
    - garmage/labels.py
    - garmage/mesh.py
    - garmage/metrics.py
    - garmage/modalities/__init__.py
    - garmage/modalities/boundary.py
    - garmage/modalities/pointcloud.py
    - garmage/modalities/preview.py
    - garmage/modalities/sketch.py
    - garmage/sewing_metrics.py
    - garmage/sewing_transfer.py
    - garmage/shards.py
    - garmage/stitch_codec.py
    - garmage/triangulate.py
    - models/__init__.py
    - models/data.py
    - models/jigsaw.py
    - models/matching.py
    - models/point_ops.py
    - models/train.py
    - models/vae.py
    - stages/__init__.py
    - stages/common.py
    - stages/train_jigsaw.py
    - stages/train_vae.py
    params:
    - train_jigsaw.size
    - train_jigsaw.max_points
    - train_jigsaw.augment
    - train_jigsaw.val_garments
    - train_jigsaw.test_garments
    - train_jigsaw.spacing
    - train_jigsaw.smooth_px
    - train_jigsaw.transfer_max_px
    - train_jigsaw.tol
    - train_jigsaw.cls_threshold
    - train_jigsaw.match_method
    - train_jigsaw.min_prob
    - train_jigsaw.max_length
    - train_jigsaw.baseline_grid
    - train_jigsaw.train.steps
    - train_jigsaw.train.batch_size
    - train_jigsaw.train.lr
    - train_jigsaw.train.weight_decay
    - train_jigsaw.train.grad_clip
    - train_jigsaw.train.warmup_steps
    - train_jigsaw.train.min_lr_ratio
    - train_jigsaw.train.seed
    - train_jigsaw.train.precision
    - train_jigsaw.train.val_every
    - train_jigsaw.train.log_every
    - train_jigsaw.train.max_seconds
    outs:
    - checkpoints/jigsaw
    metrics:
    - metrics/jigsaw.json:
        cache: false
  embed_text:
    cmd: garmage stage embed_text
    deps:
    - data/garmages
    - garmage/__init__.py
    - garmage/config.py
    - garmage/curves.py
    - garmage/decode.py
    - garmage/frames.py
    - garmage/garmage_image.py
    - garmage/garment.py
    - garmage/io/__init__.py
    - garmage/io/atomic.py
    - garmage/io/garmageset.py
    - garmage/io/garmentcode.py
    - garmage/io/glb.py
    - garmage/io/obj.py
    - garmage/io/safe.py
    - garmage/io/sidecar.py
    - garmage/labels.py
    - garmage/mesh.py
    - garmage/metrics.py
    - garmage/modalities/__init__.py
    - garmage/modalities/boundary.py
    - garmage/modalities/pointcloud.py
    - garmage/modalities/preview.py
    - garmage/modalities/sketch.py
    - garmage/shards.py
    - garmage/stitch_codec.py
    - garmage/triangulate.py
    - models/__init__.py
    - models/data.py
    - models/text.py
    - models/train.py
    - models/vae.py
    - stages/__init__.py
    - stages/common.py
    - stages/embed_text.py
    - stages/train_vae.py
    params:
    - embed_text.encoder
    - embed_text.max_tokens
    - embed_text.variants
    - embed_text.drop_prob
    - embed_text.seed
    outs:
    - data/text
  train_dit:
    cmd: garmage stage train_dit
    deps:
    - data/tokens
    - data/text
    - garmage/__init__.py
    - garmage/config.py
    - garmage/curves.py
    - garmage/decode.py
    - garmage/frames.py
    - garmage/garmage_image.py
    - garmage/garment.py
    - garmage/io/__init__.py
    - garmage/io/atomic.py
    - garmage/io/garmageset.py
    - garmage/io/garmentcode.py
    - garmage/io/glb.py
    - garmage/io/obj.py
    - garmage/io/safe.py
    - garmage/io/sidecar.py
    - garmage/labels.py
    - garmage/mesh.py
    - garmage/metrics.py
    - garmage/modalities/__init__.py
    - garmage/modalities/boundary.py
    - garmage/modalities/pointcloud.py
    - garmage/modalities/preview.py
    - garmage/modalities/sketch.py
    - garmage/shards.py
    - garmage/stitch_codec.py
    - garmage/triangulate.py
    - models/__init__.py
    - models/data.py
    - models/diffusion.py
    - models/dit.py
    - models/text.py
    - models/train.py
    - models/vae.py
    - stages/__init__.py
    - stages/common.py
    - stages/embed_text.py
    - stages/train_dit.py
    - stages/train_vae.py
    params:
    - train_dit.size
    - train_dit.prediction
    - train_dit.geometry_weight
    - train_dit.cond_drop
    - train_dit.val_garments
    - train_dit.train.steps
    - train_dit.train.batch_size
    - train_dit.train.lr
    - train_dit.train.weight_decay
    - train_dit.train.grad_clip
    - train_dit.train.warmup_steps
    - train_dit.train.seed
    - train_dit.train.precision
    - train_dit.train.ema_decay
    - train_dit.train.val_every
    - train_dit.train.log_every
    - train_dit.train.max_seconds
    outs:
    - checkpoints/dit
  generate:
    cmd: garmage stage generate
    deps:
    - checkpoints/dit
    - checkpoints/vae
    - garmage/__init__.py
    - garmage/config.py
    - garmage/curves.py
    - garmage/decode.py
    - garmage/frames.py
    - garmage/garmage_image.py
    - garmage/garment.py
    - garmage/io/__init__.py
    - garmage/io/atomic.py
    - garmage/io/garmageset.py
    - garmage/io/garmentcode.py
    - garmage/io/glb.py
    - garmage/io/obj.py
    - garmage/io/safe.py
    - garmage/io/sidecar.py
    - garmage/labels.py
    - garmage/mesh.py
    - garmage/metrics.py
    - garmage/modalities/__init__.py
    - garmage/modalities/boundary.py
    - garmage/modalities/pointcloud.py
    - garmage/modalities/preview.py
    - garmage/modalities/sketch.py
    - garmage/shards.py
    - garmage/stitch_codec.py
    - garmage/triangulate.py
    - models/__init__.py
    - models/data.py
    - models/diffusion.py
    - models/dit.py
    - models/text.py
    - models/train.py
    - models/vae.py
    - stages/__init__.py
    - stages/common.py
    - stages/embed_text.py
    - stages/generate.py
    - stages/train_dit.py
    - stages/train_vae.py
    params:
    - generate.prompts
    - generate.samples
    - generate.seed
    - generate.steps
    - generate.guidance
    - generate.sampler
    outs:
    - outputs/generate
  evaluate:
    cmd: garmage stage evaluate
    deps:
    - checkpoints/dit
    - checkpoints/vae
    - data/garmages
    - garmage/__init__.py
    - garmage/config.py
    - garmage/curves.py
    - garmage/decode.py
    - garmage/frames.py
    - garmage/garmage_image.py
    - garmage/garment.py
    - garmage/generation_metrics.py
    - garmage/io/__init__.py
    - garmage/io/atomic.py
    - garmage/io/garmageset.py
    - garmage/io/garmentcode.py
    - garmage/io/glb.py
    - garmage/io/obj.py
    - garmage/io/safe.py
    - garmage/io/sidecar.py
    - garmage/labels.py
    - garmage/mesh.py
    - garmage/metrics.py
    - garmage/modalities/__init__.py
    - garmage/modalities/boundary.py
    - garmage/modalities/pointcloud.py
    - garmage/modalities/preview.py
    - garmage/modalities/sketch.py
    - garmage/shards.py
    - garmage/stitch_codec.py
    - garmage/triangulate.py
    - models/__init__.py
    - models/data.py
    - models/diffusion.py
    - models/dit.py
    - models/text.py
    - models/train.py
    - models/vae.py
    - stages/__init__.py
    - stages/common.py
    - stages/embed_text.py
    - stages/evaluate.py
    - stages/generate.py
    - stages/train_dit.py
    - stages/train_vae.py
    params:
    - evaluate.points
    - evaluate.grid
    - evaluate.nn_points
    - evaluate.repeats
    - evaluate.steps
    - evaluate.guidance
    - evaluate.cond_samples
    - evaluate.min_reference
    - evaluate.seed
    outs:
    - outputs/evaluate
    metrics:
    - metrics/generation.json:
        cache: false
