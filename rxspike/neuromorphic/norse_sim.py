"""Norse in the loop: a spiking function's network simulated, time-stepped, by Norse.

:class:`NorseFunction` is a batched function like :class:`~rxspike.spiking.SpikingFunction`
(the unscented transform and the agent take it). Per evaluation rxspike does what the host of
a chip does: it selects and clips each point's pieces and computes the input currents of
every population (rxspike's own, :meth:`SpikingFunction.network`), and the initial voltages.
Norse (1.1.0, ``norse.torch.from_nir``) runs the spiking part as a NIR graph at a stated time
step ``dt``:

    drive   Input (n_P + N_Q)        per point: the P currents, then Q's constant current
    P.drive Linear [I 0]             -> P  LIF (all input populations, tau_rc, r = 1)
    Q.drive Linear [0 I]             -> output CubaLIF (tau_syn = tau_s, tau_mem = tau_rc)
    P.weights Linear (N_Q, n_P)      P -> Q, w_ji / dt

in normalised units (threshold 1, reset 0, ``v_leak = 0``: Norse's CubaLIF applies ``v_leak``
to its synapse too, and its LIF resets to 0). Q's synaptic current starts at its constant
value. The read-out (Norse 1.1.0 has no ``LI``) stays on the host: Q's spikes, at the end of
their step, are filtered exactly and averaged over the same window, then decoded.

Why ``w / dt``: Norse emits a spike as 1 in one step and its synapse adds ``dt/tau_syn`` times
the weighted input per step, so a unit-area Dirac (rxspike's and NIR's continuous-time spike,
a jump of ``w/tau_syn``) is a weight of ``w/dt``. The remaining differences from the
event-driven result are the time discretisation (forward Euler, spike times on the grid) and
float32 arithmetic; docs/neuromorphic.md reports the RMSE against ``dt``.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from rxspike.errors import BuildError
from rxspike.nef import BuiltEnsemble
from rxspike.spiking.function import BuiltPiece, SpikingFunction

__all__ = ["NorseFunction", "norse_available"]


def norse_available() -> bool:
    """Whether torch and Norse import (the tests skip without torch)."""
    try:
        import norse.torch  # noqa: F401
        import torch  # noqa: F401
    except ImportError:
        return False
    return True


class NorseFunction:
    """``sf``'s network form simulated by Norse at time step ``dt`` (s); see the module
    docstring. Batched: ``nf(s, u)`` -> ``(n, m)``; :meth:`evaluate` returns the values and
    the spike counts.

    Raises:
        BuildError: ``sf`` is not in the network form or has a population with ``tau_ref > 0``
            (Norse's LIF has no refractory period).
        ImportError: torch or Norse are missing.
    """

    batched = True

    def __init__(self, sf: SpikingFunction, dt: float = 1e-4) -> None:
        import torch  # noqa: F401  (fail early, with the ImportError)

        if sf.form != "network":
            raise BuildError(f"{sf.name}: Norse runs the network form (P -> Q), got {sf.form!r}")
        assert sf.output is not None and sf.output_v0 is not None  # the network form has both
        self._output: BuiltEnsemble = sf.output
        self._output_v0: np.ndarray = sf.output_v0
        lifs = [p.ensemble.lif for ps in sf.pieces for p in ps] + [self._output.lif]
        if any(lif.tau_ref != 0 for lif in lifs):
            raise BuildError(f"{sf.name}: Norse's LIF has no refractory period; build with "
                             f"tau_ref=0 or use rxspike.neuromorphic.without_refractory")
        if not (np.isfinite(dt) and dt > 0):
            raise BuildError(f"NorseFunction: dt must be a positive time, got {dt}")
        if len({lif.tau_rc for lif in lifs}) != 1:
            raise BuildError(f"{sf.name}: Norse runs one membrane time constant here")
        self.function = sf
        self.dt = float(dt)
        self.name = f"{sf.name} (Norse, dt={dt:g} s)"
        self.__name__ = self.name
        self.input_sizes = sf.input_sizes
        self.form = "network"
        t_end = sf.readout.settle + sf.readout.window
        self.steps = round(t_end / self.dt)
        if abs(self.steps * self.dt - t_end) > 1e-9 * t_end:
            raise BuildError(f"NorseFunction: dt={dt} must divide the run time {t_end} s")
        self._sizes = [p.ensemble.n_neurons for ps in sf.pieces for p in ps]
        self._n_p = int(sum(self._sizes))
        self._n_q = self._output.n_neurons
        self.graph = self._graph()
        self._module = self._load()

    # -- the NIR graph Norse reads --------------------------------------------------------

    def _populations(self) -> list[BuiltPiece]:
        return [p for ps in self.function.pieces for p in ps]

    def _graph(self) -> Any:
        """The exported graph's nodes, merged into one Input and one LIF (nirtorch feeds one
        Input node), normalised, spikes as ``1/dt``-weighted pulses."""
        import nir

        sf, n_p, n_q = self.function, self._n_p, self._n_q
        post = self._output
        span = post.lif.span
        k_post = post.scaled_encoders / span
        tau_rc = post.lif.tau_rc
        width = sum(p.ensemble.dimensions + 1 for p in self._populations())
        encode = np.zeros((n_p, width))
        q_drive = np.zeros((n_q, width))
        weights = np.zeros((n_q, n_p))
        row = col = 0
        for p in self._populations():
            ens = p.ensemble
            n, k = ens.n_neurons, ens.dimensions
            encode[row : row + n, col : col + k] = ens.scaled_encoders / ens.lif.span
            encode[row : row + n, col + k] = ens.effective_bias / ens.lif.span
            q_drive[:, col + k] = k_post @ ens.decoders.offset
            weights[:, row : row + n] = k_post @ ens.decoders.matrix.T
            row, col = row + n, col + k + 1
        nodes = {
            "drive": nir.Input(np.array([width])),
            "P_encode": nir.Affine(encode, np.zeros(n_p)),
            "P": nir.LIF(tau=np.full(n_p, tau_rc), r=np.ones(n_p), v_leak=np.zeros(n_p),
                         v_threshold=np.ones(n_p), v_reset=np.zeros(n_p)),
            "P_weights": nir.Linear(weights / self.dt),
            "Q_drive": nir.Affine(q_drive, post.effective_bias / span),
            "output": nir.CubaLIF(tau_syn=np.full(n_q, sf.readout.tau_s),
                                  tau_mem=np.full(n_q, tau_rc), r=np.ones(n_q),
                                  v_leak=np.zeros(n_q), v_threshold=np.ones(n_q),
                                  v_reset=np.zeros(n_q)),
            "y": nir.Output(np.array([n_q])),
        }
        edges = [("drive", "P_encode"), ("P_encode", "P"), ("P", "P_weights"),
                 ("P_weights", "output"), ("drive", "Q_drive"), ("Q_drive", "output"),
                 ("output", "y")]
        return nir.NIRGraph(nodes, edges)

    def _load(self) -> Any:
        import norse.torch

        with warnings.catch_warnings():  # nirtorch.load warns of its own deprecation
            warnings.simplefilter("ignore", DeprecationWarning)
            return norse.torch.from_nir(self.graph, dt=self.dt)

    # -- evaluation -----------------------------------------------------------------------

    def __call__(self, *inputs: np.ndarray) -> np.ndarray:
        values: np.ndarray = self.evaluate(self.function.stack_inputs(*inputs))["values"]
        return values

    def drive(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """rxspike's routing of each point: per piece its clipped inputs and its gate (1, or
        zeros when gated off), ``(n, sum_p (k_p + 1))``, and the initial voltages of P
        ``(n, n_P)`` and Q ``(n, N_Q)``."""
        sf = self.function
        x = sf._check_points(points)
        n = x.shape[0]
        _, _, jobs = sf.route(x)
        cols: dict[tuple[int, int], int] = {}
        at = 0
        for t, ps in enumerate(sf.pieces):
            for k, p in enumerate(ps):
                cols[(t, k)] = at
                at += p.ensemble.dimensions + 1
        drive = np.zeros((n, at))
        for t, k, rows, inputs in jobs:
            c = cols[(t, k)]
            drive[rows, c : c + inputs.shape[1]] = inputs
            drive[rows, c + inputs.shape[1]] = 1.0
        v_p = np.tile(np.concatenate([p.v0 for p in self._populations()]), (n, 1))
        v_q = np.tile(self._output_v0, (n, 1))
        return drive, v_p, v_q

    def currents(self, points: np.ndarray) -> np.ndarray:
        """The P currents ``(n, n_P)`` Norse computes from :meth:`drive` (float32; equal to
        rxspike's own within float32 rounding)."""
        import torch

        drive, _, _ = self.drive(points)
        with torch.no_grad():
            currents: np.ndarray = self._module.P_encode(
                torch.as_tensor(drive, dtype=torch.float32)
            ).numpy()
            return currents

    def evaluate(self, points: np.ndarray, *, executor: bool = False) -> dict[str, Any]:
        """Values ``(n, m)`` and the spike counts of P and Q (``input_spikes``,
        ``output_spikes``) of one Norse run of all points, with Q's spike times.

        By default the Norse modules of the loaded graph are stepped here in the graph's
        order, the constant drives (``P_encode``, ``Q_drive``) computed once;
        ``executor=True`` steps the whole graph through nirtorch's executor instead (the same
        spikes, tested; slower by its per-node overhead)."""
        import torch
        from norse.torch.functional.leaky_integrator_box import LIBoxState
        from norse.torch.functional.lif_box import LIFBoxFeedForwardState

        sf = self.function
        x = sf._check_points(points)
        drive_np, v_p, v_q = self.drive(x)
        n = x.shape[0]
        mod = self._module
        drive = torch.as_tensor(drive_np, dtype=torch.float32)
        q_steps, p_total = [], 0
        with torch.no_grad():
            p_current = mod.P_encode(drive)
            q_const = mod.Q_drive(drive)
            p_state = LIFBoxFeedForwardState(v=torch.as_tensor(v_p, dtype=torch.float32))
            q_state = (LIBoxState(v=q_const.clone()),
                       LIFBoxFeedForwardState(v=torch.as_tensor(v_q, dtype=torch.float32)))
            if executor:
                from nirtorch.graph_executor import GraphExecutorState

                # nirtorch runs "output" before "Q_drive" (depth first) and then reads the
                # drive of the previous step: seed that cache with the constant
                state = GraphExecutorState(state={"P": (p_state,), "output": (q_state,)},
                                           cache={"Q_drive": q_const})
                for _ in range(self.steps):
                    _, state = mod(drive, state)
                    q_steps.append(state.cache["output"].numpy().astype(bool))
                    p_total += int(state.cache["P"].sum())
            else:
                for _ in range(self.steps):
                    z_p, p_state = mod.P(p_current, p_state)
                    z_q, q_state = mod.output(mod.P_weights(z_p) + q_const, q_state)
                    q_steps.append(z_q.numpy().astype(bool))
                    p_total += int(z_p.sum())
        spikes = np.stack(q_steps, axis=0)  # (steps, n, N_Q)
        step, row, neuron = np.nonzero(spikes)
        times = (step + 1) * self.dt  # a spike is emitted at the end of its step
        r = sf.readout
        t0, t1 = r.settle, r.settle + r.window
        w = np.where(times < t1, np.exp(-np.maximum(t0 - times, 0.0) / r.tau_s)
                     - np.exp(-(t1 - times) / r.tau_s), 0.0)
        activity = np.zeros((n, self._n_q))
        np.add.at(activity, (row, neuron), w)
        activity /= r.window
        z = self._output.decode(activity)
        values = x @ sf.linear.T + z @ sf.combine.T + sf.offset
        return {"values": values, "input_spikes": p_total, "output_spikes": int(step.size),
                "output_times": times, "output_rows": row, "output_neurons": neuron}
