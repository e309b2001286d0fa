"""Multi-view near-light SfS known answers: a tilted plane seen from neighbours along the optical axis."""

from __future__ import annotations

import numpy as np
import pytest

from recon.sfs.multiview import NeighbourView, ViewTerms
from recon.sfs.near_light import near_light_sfs
from recon.sfs.near_light_model import render_radiance
from tests import tolerances as tol
from tests.test_sfs_near_light import pinhole_rays

N, F = 64, 40.0
C = (N - 1) / 2
LIGHTS = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]])
I0, MU, RHO = 100.0, 1.0, 0.6
NORMAL = np.array([0.3, 0.1, -1.0]) / np.linalg.norm([0.3, 0.1, -1.0])
OFFSET = NORMAL @ np.array([0.0, 0.0, 20.0])  # the plane n . X = OFFSET passes through (0, 0, 20) mm
BASELINES = (1.0, 2.0, -1.0)  # mm along the optical axis


def project(X):
    X = np.asarray(X, np.float64).reshape(-1, 3)
    return np.stack([F * X[:, 0] / X[:, 2] + C, F * X[:, 1] / X[:, 2] + C], 1)


def plane_depth(rays, b):
    """z-depth of the plane seen from a camera ``b`` mm further along the reference's optical axis."""
    return (OFFSET - b * NORMAL[2]) / (rays @ NORMAL)


def scene():
    rays = pinhole_rays(N, F)
    z = plane_depth(rays, 0.0)
    views = []
    for b in BASELINES:
        T = np.eye(4)
        T[2, 3] = -b  # neighbour-from-reference: the neighbour sits b mm ahead
        views.append(NeighbourView(render_radiance(plane_depth(rays, b), rays, LIGHTS, I0, MU, RHO),
                                   np.ones((N, N), bool), T))
    return rays, z, render_radiance(z, rays, LIGHTS, I0, MU, RHO), views


def test_residuals_vanish_at_the_true_depth_and_not_elsewhere():
    rays, z, L, views = scene()
    valid = np.ones((N, N), bool)
    terms = ViewTerms(views, rays, L, valid, project, (N, N), LIGHTS, I0, MU, None, None, 1.0, z)
    assert terms.size > 0.8 * len(views) * N * N  # nearly every pixel is seen by every neighbour
    at_truth = terms.residuals(z)
    assert np.abs(at_truth).max() < tol.SFS_MULTIVIEW_RESIDUAL_ATOL
    # 10 % too far: the ratio of the two views' falloff no longer matches
    assert np.sqrt(np.mean(terms.residuals(1.1 * z) ** 2)) > 10 * tol.SFS_MULTIVIEW_RESIDUAL_ATOL


def test_multiview_recovers_the_depth_a_wrong_albedo_biases():
    """The albedo cancels in the ratio of two views: with a 30 % wrong albedo the single-view depth is off by
    about sqrt(1.3) - 1; the neighbours' ratios bring it back."""
    rays, z, L, views = scene()
    wrong = 1.3 * RHO
    z1 = near_light_sfs(L, rays, LIGHTS, I0, MU, wrong, levels=1)
    e1 = np.sqrt(np.nanmean((z1 / z - 1) ** 2))
    assert e1 > 0.1
    z2 = near_light_sfs(L, rays, LIGHTS, I0, MU, wrong, levels=1, z_init=z1, views=views, project=project,
                        view_weight=100.0, refine_iter=20)
    assert np.sqrt(np.nanmean((z2 / z - 1) ** 2)) < tol.SFS_MULTIVIEW_REL


def test_views_need_a_projection_and_the_solve_level_grid():
    rays, z, L, views = scene()
    with pytest.raises(ValueError, match="project"):
        near_light_sfs(L, rays, LIGHTS, I0, MU, RHO, levels=1, z_init=z, views=views)
    small = [NeighbourView(v.radiance[::2, ::2], v.valid[::2, ::2], v.T_nr) for v in views]
    with pytest.raises(ValueError, match="solve level"):
        near_light_sfs(L, rays, LIGHTS, I0, MU, RHO, levels=1, z_init=z, views=small, project=project)
