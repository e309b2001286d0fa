"""recon: the Turan et al. GI-tract reconstruction pipeline, validated against simgi's ground truth.

Algorithms take arrays and camera parameters (never simgi objects), so they run on real images too;
only :mod:`recon.evaluate` reads ground truth, through the dataset reader.
"""

__version__ = "0.1.0"
