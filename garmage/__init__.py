"""GarmageNet core library: pure computation, no Prefect/MLflow/DVC imports.

The garment data model (:mod:`garmage.garment`), readers and writers (:mod:`garmage.io`), configuration
(:mod:`garmage.config`) and the pipeline stages as pure functions (:mod:`garmage.stages`).
"""

__version__ = "0.1.0"
