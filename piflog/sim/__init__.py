"""The simulated Peg-in-Hole sweep (paper sections 3.2-3.4): scene, action path, trial, sweep.

- the scene description (geometry, drive, noise, markers, camera) is :mod:`piflog.scene`.
- :mod:`piflog.sim.path`: the four-step action path from (x, phi), pure functions.
- :mod:`piflog.sim.meshes`: the crate's prisms and the one OBJ writer (no pybullet).
- :mod:`piflog.sim.drive`: the compliant drive's law, a pure function (no pybullet).
- :mod:`piflog.sim.camera`: the scene camera's model, pose and rendering.
- :mod:`piflog.sim.world`: the pybullet scene: builds the world, drives the bottle, renders.
- :mod:`piflog.sim.trial`: one trial (noise, drive, forces, verdict) and its recording.
- :mod:`piflog.sim.sweep`: the sweep over a grid with a process pool, shards, resume.
- :mod:`piflog.sim.ray_backend`: the same trials as Ray tasks.
"""
