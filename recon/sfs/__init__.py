"""Shape from shading: Tsai-Shah (distant light, up to scale) and near-light perspective (metric depth).

- :func:`recon.sfs.tsai_shah.tsai_shah`: the seed paper's linear method (Tsai & Shah 1994).
- :func:`recon.sfs.illuminant.estimate_illuminant`: slant, tilt, albedo (Zheng & Chellappa 1991).
- :func:`recon.sfs.near_light.near_light_sfs`: metric depth under the capsule's LEDs, inverting the forward
  model of :mod:`recon.sfs.near_light_model` (:func:`render_radiance`, :func:`radiance_from_codes`).
"""

from recon.sfs.illuminant import Illuminant, estimate_illuminant
from recon.sfs.near_light import near_light_sfs
from recon.sfs.near_light_model import radiance_from_codes, render_radiance
from recon.sfs.tsai_shah import tsai_shah

__all__ = ["Illuminant", "estimate_illuminant", "near_light_sfs", "radiance_from_codes", "render_radiance",
           "tsai_shah"]
