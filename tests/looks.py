"""Scene looks pinned by tests whose known answers were set on them (``--set`` keys on ``scenes/stomach.toml``).

Pinning the look keeps such a test about its method, not about the scene's current defaults: the default scene
moved to the realism-tuned look on 2026-12-22 (docs/realism.md) and may move again.
"""

#: The default scene's look until 2026-12-22: camera down the lumen, grey highlights of a rougher film, the
#: former albedo and vessel density, fixed exposure (bench/bench_realism.py's ``former``).
FORMER_LOOK = ("trajectory.look=lumen", "material.film_roughness=0.08", "lights.intensity=600",
               "material.vessel_density=1.0", "material.albedo_mean=[0.75, 0.35, 0.30]",
               "camera.auto_exposure=false")
