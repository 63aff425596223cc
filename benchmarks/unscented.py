"""Benchmark: one pass of the Mountain Car transition node through the unscented transform.

The agent's planning graph has one such node per time slice: inputs ``s`` (2-D, covariance
``1e-4`` or ``1e-12`` scale, correlated) and ``u`` (1-D, prior variance ``1e12``), output the next
state (2-D); the backward message comes from a goal of variance ``1e8`` or ``1e-8`` plus the
transition noise ``1e-4`` (moment form, as the Gaussian noise node sends it). ``f`` is
``rxspike.mountain_car.physics.transition``, batched (one call for the 7 sigma points). The four
combinations are cycled. ``--json`` prints one JSON object, ``--json-out FILE`` writes it; times
are microseconds per pass, medians over ``--repeats`` runs of ``--passes`` passes:

- ``f_us``: the batched ``f`` alone on 7 points;
- ``forward_us`` / ``forward_backward_us``: ``Unscented().evaluate`` + ``forward_message``
  (+ ``backward_message_list``), the calls the reactive node makes, returning Gaussian messages;
  with the compiled small-node kernels (:mod:`rxspike.approx.small`) when numba is available;
- ``numpy_forward_us`` / ``numpy_forward_backward_us``: the same with the kernels disabled
  (``rxspike.approx.small.ENABLED = False``: the numpy path);
- ``textbook_forward_us`` / ``textbook_forward_backward_us``: a plain numpy textbook UT in the
  same run (Cholesky of the joint covariance, weighted sums, RTS gain with
  ``inv(V_y + V_b)``, messages as ``inv(marginal) - inv(forward)``; no square roots, no scaling,
  arrays only, no message objects);
- ``textbook_max_rel_err_u_precision``: worst relative error of the textbook control-message
  precision against rxspike's over the four cases (the reason for the square-root form);
- ``compile_s``: wall time of the first pass in this process (numba compilation, once).
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from rxspike._args import add_json_flags, emit_json
from rxspike.approx import Unscented, batched, small
from rxspike.gaussian import Gaussian
from rxspike.mountain_car.physics import transition

Case = tuple[Gaussian, Gaussian, Gaussian]


def cases() -> list[Case]:
    """The four (state, control, output backward) message combinations."""
    corr = np.array([[1.0, 0.3], [0.3, 2.0]])
    out = []
    for scale in (1e-4, 1e-12):
        for goal_var in (1e8, 1e-8):
            s = Gaussian(np.array([-0.5, 0.01]), scale * corr)
            u = Gaussian(np.zeros(1), np.array([[1e12]]))
            back = Gaussian(np.array([0.5, 0.0]), (goal_var + 1e-4) * np.eye(2))
            out.append((s, u, back))
    return out


def textbook(
    f: Callable[..., np.ndarray],
    case: Case,
    backward: bool,
    alpha: float = 1.0,
    beta: float = 2.0,
    kappa: float = 0.0,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Textbook UT pass in plain numpy: forward moments, and with ``backward`` the (xi, W)
    messages to s and u; returns ``[(m_y, V_y)]`` or the two messages."""
    s, u, back = case
    m = np.concatenate([s.mean, u.mean])
    d = m.shape[0]
    v = np.zeros((d, d))
    v[:2, :2], v[2:, 2:] = s.cov, u.cov
    lam = alpha * alpha * (d + kappa) - d
    root = np.linalg.cholesky(v) * math.sqrt(d + lam)
    x = np.vstack([m, m + root.T, m - root.T])
    wm = np.full(2 * d + 1, 0.5 / (d + lam))
    wm[0] = lam / (d + lam)
    wc = wm.copy()
    wc[0] += 1.0 - alpha * alpha + beta
    y = f(x[:, :2], x[:, 2:])
    m_y = wm @ y
    dy, dx = y - m_y, x - m
    v_y = (wc[:, None] * dy).T @ dy
    if not backward:
        return [(m_y, v_y)]
    cross = (wc[:, None] * dx).T @ dy
    gain = cross @ np.linalg.inv(v_y + back.cov)
    m_post = m + gain @ (back.mean - m_y)
    v_post = v - gain @ cross.T
    msgs = []
    for sl in (slice(0, 2), slice(2, 3)):
        w_marg, w_fwd = np.linalg.inv(v_post[sl, sl]), np.linalg.inv(v[sl, sl])
        msgs.append((w_marg @ m_post[sl] - w_fwd @ m[sl], w_marg - w_fwd))
    return msgs


def per_pass_us(run: Callable[[Case], Any], data: list[Case], passes: int, repeats: int) -> float:
    """Median over ``repeats`` of the mean time per pass (microseconds), cycling the cases."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        for i in range(passes):
            run(data[i % len(data)])
        times.append((time.perf_counter() - start) / passes * 1e6)
    return round(statistics.median(times), 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--passes", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=7)
    add_json_flags(parser, "the results")
    args = parser.parse_args()
    g = batched(transition)
    ut = Unscented()
    data = cases()

    def forward(case: Case) -> Gaussian:
        return ut.forward_message(ut.evaluate(g, case[:2]))

    def forward_backward(case: Case) -> tuple[Gaussian, tuple[Gaussian, ...]]:
        stats = ut.evaluate(g, case[:2])
        return ut.forward_message(stats), ut.backward_message_list(stats, case[2])

    start = time.perf_counter()
    forward_backward(data[0])
    compile_s = time.perf_counter() - start
    points = ut.evaluate(g, data[0][:2]).points

    def bench(run: Callable[[Case], Any]) -> float:
        return per_pass_us(run, data, args.passes, args.repeats)

    result: dict[str, Any] = {
        "benchmark": "unscented_mountain_car_node",
        "compiled_kernels": bool(small.ENABLED),
        "compile_s": round(compile_s, 3),
        "f_us": bench(lambda _c: g(points[:, :2], points[:, 2:])),
        "forward_us": bench(forward),
        "forward_backward_us": bench(forward_backward),
    }
    enabled = small.ENABLED
    small.ENABLED = False
    try:
        result["numpy_forward_us"] = bench(forward)
        result["numpy_forward_backward_us"] = bench(forward_backward)
    finally:
        small.ENABLED = enabled
    result["textbook_forward_us"] = bench(lambda c: textbook(transition, c, False))
    result["textbook_forward_backward_us"] = bench(lambda c: textbook(transition, c, True))
    worst = 0.0
    for case in data:
        ref = forward_backward(case)[1][1].precision
        book = textbook(transition, case, True)[1][1]
        err = float(np.abs(book - ref).max() / np.abs(ref).max())
        worst = max(worst, err if math.isfinite(err) else math.inf)
    result["textbook_max_rel_err_u_precision"] = float(f"{worst:.3g}")
    emit_json(args, result)


if __name__ == "__main__":
    main()
