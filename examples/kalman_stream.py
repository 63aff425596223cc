# %% [markdown]
# # A Kalman filter on a stream: `observations.pipe(kalman_filter(...))`
#
# Tracks a 2-D rotating state from noisy observations (RxInfer's README model); every
# observation is one propagation wave on a single reactive time slice. Some observations are
# missing (None): the filter then emits the prediction.
#
# Run it as a script, `python examples/kalman_stream.py`, or open it as a notebook
# (`jupytext --to notebook examples/kalman_stream.py`).

# %%
from __future__ import annotations

import numpy as np
import reactivex
from reactivex import operators as ops

from rxspike.gaussian import Gaussian
from rxspike.models.operators import kalman_filter

# %% [markdown]
# ## Data
#
# The state rotates by `theta = pi / 15` per step; 12 observations of `C x` with noise `R`,
# the 5th and 6th missing.

# %%
theta = np.pi / 15
A = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
C, Q, R = np.diag([1.3, 0.7]), 0.05 * np.eye(2), 10.0 * np.eye(2)
rng = np.random.default_rng(1)
x, observations = np.array([10.0, -10.0]), []
for t in range(12):
    x = rng.multivariate_normal(A @ x, Q)
    y = rng.multivariate_normal(C @ x, R)
    observations.append(None if t in (4, 5) else y)

# %% [markdown]
# ## Filter
#
# The operator emits one posterior `q(x_t | y_1:t)` per observation; here the first eight.

# %%
prior = Gaussian(np.zeros(2), 100.0 * np.eye(2))
reactivex.from_iterable(observations).pipe(
    kalman_filter(A, Q, C, R, prior),
    ops.map(lambda q: (q.mean, np.sqrt(q.var))),
    ops.take(8),
).subscribe(
    lambda ms: print(f"posterior mean {np.round(ms[0], 3)}  std {np.round(ms[1], 3)}"),
    lambda err: print("error:", err),
)
