"""GarmageNet core library: pure computation, no Prefect/MLflow/DVC imports.

The garment data model (:mod:`garmage.garment`), readers and writers (:mod:`garmage.io`), configuration
(:mod:`garmage.config`: the params machinery). Stages, orchestration and the CLI live above it (stages/, tasks/, flows/, cli/).
"""

__version__ = "0.1.0"
