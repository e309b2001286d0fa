"""``recon validate``: the seed paper's experiments on synthetic sequences, scored against ground truth.

- :mod:`recon.validate.cache`: rendered sequences cached by scene hash;
- :mod:`recon.validate.pipeline`: one reconstruction (preprocessing switches, SfS method, map route) of a
  group of frames, scored with :mod:`recon.evaluate`;
- :mod:`recon.validate.experiments`: which sequences, groups, methods and ablations are run (Fig. 9, Fig. 10);
- :mod:`recon.validate.stress`: the peristalsis amplitude sweep;
- :mod:`recon.validate.report`: results.json, report.md/html, plots and the mesh overlay.
"""
