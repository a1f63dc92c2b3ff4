"""The simulated Peg-in-Hole sweep (paper sections 3.2-3.4): scene, action path, trial, sweep.

- the scene description (geometry, drive, noise, markers, camera) is :mod:`piflog.scene`.
- :mod:`piflog.sim.path`: the four-step action path from (x, phi), pure functions.
- :mod:`piflog.sim.scene`: the pybullet scene with its compliant drive and camera.
- :mod:`piflog.sim.trial`: one trial (noise, drive, forces, verdict) and its recording.
- :mod:`piflog.sim.sweep`: the sweep over a grid with a process pool, shards, resume.
- :mod:`piflog.sim.ray_backend`: the same trials as Ray tasks.
"""
