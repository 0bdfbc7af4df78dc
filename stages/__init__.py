"""Pipeline stages as pure functions: read inputs, compute, write outputs, return a report.

Each stage function is what ``dvc repro`` (through the ``garmage`` CLI), the Prefect flow and the CLI all
call. A stage writes its outputs into a fresh temporary folder and swaps it in only when complete, so a
failed run never leaves a half-written output nor destroys the previous one. Every output folder carries a
``manifest.json`` with the SHA-256 of each file, the stage's params and its figures.
"""
