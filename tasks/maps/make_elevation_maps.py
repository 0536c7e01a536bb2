"""The elevation maps of the shipped tasks (re-run to regenerate them): vertices x, y (m, a uniform grid), z (nx, ny)
the ground's height at each (m). ``hills.npz``: rolling hills up to 5 cm; ``rough.npz``: 40 random smooth mounds
(Gaussian bumps 1-3.5 cm high, 15-35 cm wide), up to 8 cm where they overlap."""

from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
x = np.round(np.arange(-1.0, 3.0001, 0.05), 6)
y = np.round(np.arange(-1.0, 1.0001, 0.05), 6)
X, Y = np.meshgrid(x, y, indexing="ij")
np.savez(HERE / "hills.npz", x=x, y=y, z=0.025 * (1 + np.sin(2 * np.pi * X / 0.9 + 0.4) * np.cos(2 * np.pi * Y / 1.3)))
rng = np.random.default_rng(7)
z = np.zeros(X.shape)
for _ in range(40):
    cx, cy, s, a = rng.uniform(-1, 3), rng.uniform(-1, 1), rng.uniform(0.15, 0.35), rng.uniform(0.01, 0.035)
    z += a * np.exp(-((X - cx) ** 2 + (Y - cy) ** 2) / (2 * s * s))
np.savez(HERE / "rough.npz", x=x, y=y, z=z)
