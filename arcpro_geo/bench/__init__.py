"""Benchmarks: datasets, baselines and the orchestration behind ``arcpro bench``.

Unlike :mod:`arcpro_geo.metrics` (pure measures), this package may import anything: the model
(through ``Predictor`` only, so importing it does not import torch), tiling and the CLI.

- :mod:`~arcpro_geo.bench.datasets`: readers of the shared reference data (LOD2 CityJSON, AHN3
  building clouds) and :func:`~arcpro_geo.bench.datasets.shared_data_root`;
- :mod:`~arcpro_geo.bench.baselines`: the baselines (oriented box, hull extrusion, footprint
  LOD1, RANSAC plane assembly);
- :mod:`~arcpro_geo.bench.cases`, :mod:`~arcpro_geo.bench.methods`, :mod:`~arcpro_geo.bench.quality`,
  :mod:`~arcpro_geo.bench.sweeps`, :mod:`~arcpro_geo.bench.speed`, :mod:`~arcpro_geo.bench.pictures`:
  the benchmark runs; :mod:`~arcpro_geo.bench.report` and :mod:`~arcpro_geo.bench.page`: result
  files and docs/benchmarks.md.
"""
