"""``recon validate``: the seed paper's experiments on synthetic sequences, scored against ground truth.

- :mod:`recon.validate.cache`: rendered sequences cached by scene hash;
- :mod:`recon.validate.pipeline`: one reconstruction (preprocessing switches, SfS method, map route) of a
  group of frames, scored with :mod:`recon.evaluate`;
- :mod:`recon.validate.plan`: the plan of a run (cameras, groups, repeats, render settings) and the scene of
  each sequence;
- :mod:`recon.validate.experiments`: which sequences, groups, methods and ablations are run (Fig. 9, Fig. 10),
  and the aggregation of their records;
- :mod:`recon.validate.stress`: the peristalsis amplitude sweep;
- :mod:`recon.validate.report`: results.json, report.md/html and their tables;
- :mod:`recon.validate.plots`: the Fig. 9 / Fig. 10 / sweep plots and the mesh overlay.

Imports go one way: ``plots`` uses ``plan``; ``report`` uses ``plan`` and ``plots``; ``experiments`` uses
``plan``, ``plots`` and ``pipeline``; ``stress`` uses ``plan`` and ``pipeline``. None imports a module that
imports it.
"""
