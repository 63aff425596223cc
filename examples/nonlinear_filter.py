# %% [markdown]
# # An unscented Kalman filter on a stream: `observations.pipe(nonlinear_filter(...))`
#
# The Mountain Car (`rxspike.mountain_car.physics.transition`) is driven by a fixed control
# sequence; only its position is observed, with noise, and the filter tracks position and
# velocity. The transition is one `Nonlinear` node with the unscented transform (alpha=1,
# beta=2, kappa=0), evaluated once per observation on all 7 sigma points (`batched`).
# Observation 5 is missing (None): the filter then emits the prediction.
#
# Run it as a script, `python examples/nonlinear_filter.py`, or open it as a notebook
# (`jupytext --to notebook examples/nonlinear_filter.py`).

# %%
from __future__ import annotations

import numpy as np
import reactivex
from reactivex import operators as ops

from rxspike.approx import Unscented, batched
from rxspike.gaussian import Gaussian
from rxspike.models.operators import nonlinear_filter
from rxspike.mountain_car.physics import transition

# %% [markdown]
# ## Data
#
# Ten steps of the car under `u_t = sign(sin(t / 4))`, with a little transition noise `Q`;
# position observations with standard deviation 0.01.

# %%
rng = np.random.default_rng(2)
Q, C, R = 1e-6 * np.eye(2), np.array([[1.0, 0.0]]), np.array([[1e-4]])
controls = [np.array([np.sign(np.sin(t / 4.0))]) for t in range(10)]
state, observations = np.array([-0.5, 0.0]), []
for t, u in enumerate(controls):
    state = transition(state, u) + rng.multivariate_normal(np.zeros(2), Q)
    observations.append(None if t == 5 else C @ state + rng.normal(0.0, 1e-2, 1))

# %% [markdown]
# ## Filter

# %%
prior = Gaussian([-0.5, 0.0], np.diag([1e-2, 1e-4]))
reactivex.from_iterable(observations).pipe(
    nonlinear_filter(
        batched(transition), Q, C, R, prior, method=Unscented(), controls=controls
    ),
    ops.map(lambda q: (q.mean, np.sqrt(q.var))),
    ops.take(8),
).subscribe(
    lambda ms: print(f"position, velocity {np.round(ms[0], 4)}  std {np.round(ms[1], 4)}"),
    lambda err: print("error:", err),
)
