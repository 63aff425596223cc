"""Learning a spiking transition from recorded transitions.

Oracles: a closed-form ridge solve (numpy) on independently computed LIF rates, the known
function behind synthetic data, the analytic Mountain Car g (as the env's ground truth and as
the spiking network built from it), the reference agent, and a second task written here.
"""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import rxspike.mountain_car as mc
from rxspike.agent import run_episode
from rxspike.cli import main
from rxspike.errors import BuildError
from rxspike.learning import (
    OnlineLearningAgent,
    OnlineTransition,
    RandomHold,
    Transitions,
    coverage_report,
    fit_spiking_function,
    initial_state_options,
    learn_transition,
    learned_agent,
    load_learned,
    load_transitions,
    plot_coverage,
    rate_values,
    record_and_learn,
    record_transitions,
    save_learned,
    save_transitions,
)
from rxspike.mountain_car.experiment import MountainCarRecord
from rxspike.nef import rates
from rxspike.spiking import OutputPopulation, Piece, SpikingFunctionSpec, Term
from rxspike.spiking.function import build_spiking_function
from rxspike.spiking.io import load_spiking_function


def two_term_spec(n: int = 60) -> SpikingFunctionSpec:
    """y = x0 + a(x0) + b(x1): two learned terms of one input each."""
    return SpikingFunctionSpec(
        input_sizes=(1, 1),
        terms=(
            Term("a", (0,), None, (Piece((-1.0, 0.0), n), Piece((0.0, 1.0), n))),
            Term("b", (1,), None, (Piece((-2.0, 2.0), n),)),
        ),
        combine=np.array([[1.0]]),
        linear=np.array([[1.0, 0.0]]),
        output=OutputPopulation(60),
    )


def truth(x: np.ndarray) -> np.ndarray:
    return x[:, :1] + 0.3 * np.abs(x[:, :1]) + 0.2 * np.tanh(x[:, 1:2])


@pytest.fixture(scope="module")
def synthetic():
    rng = np.random.default_rng(1)
    x = np.column_stack([rng.uniform(-1, 1, 600), rng.uniform(-2, 2, 600)])
    return x, truth(x)


def test_fit_is_the_joint_ridge_solve(synthetic):
    x, y = synthetic
    sf = fit_spiking_function(two_term_spec(), x, y, seed=3, form="direct", reg=0.1)
    # independent oracle: rates from the LIF formula at the routed, clipped inputs, one ridge
    blocks = []
    for t, cols in enumerate(sf.term_inputs):
        for p in sf.pieces[t]:
            sub = x[:, list(cols)]
            dist = [
                np.maximum(np.maximum(q.low - sub, sub - q.high), 0).sum(1) for q in sf.pieces[t]
            ]
            mine = np.argmin(np.stack(dist, 1), 1) == sf.pieces[t].index(p)
            z = (np.clip(sub, p.low, p.high) - p.ensemble.center) / p.ensemble.scale
            j = z @ p.ensemble.encoders.T * p.ensemble.gain + p.ensemble.bias
            blocks.append(rates(j, p.ensemble.lif) * mine[:, None])
    a = np.hstack(blocks)
    lam = a.shape[0] * (0.1 * a.max()) ** 2
    target = y[:, 0] - x[:, 0]
    d = np.linalg.solve(a.T @ a + lam * np.eye(a.shape[1]), a.T @ target)
    fitted = np.concatenate([p.ensemble.decoders.matrix[:, 0] for ps in sf.pieces for p in ps])
    np.testing.assert_allclose(fitted, d, rtol=1e-6, atol=1e-12 * np.abs(d).max())
    # and the fit recovers the function behind the data (rate model and spikes)
    grid = np.column_stack([np.linspace(-0.95, 0.95, 40), np.linspace(-1.9, 1.9, 40)])
    assert np.sqrt(np.mean((rate_values(sf, grid) - truth(grid)) ** 2)) < 0.01
    net = sf.with_form("network")
    assert np.sqrt(np.mean((net.evaluate(grid).values - truth(grid)) ** 2)) < 0.03


def test_learned_terms_need_data_and_shapes_are_checked(synthetic):
    x, y = synthetic
    with pytest.raises(BuildError, match="term 'a' has no function"):
        build_spiking_function(two_term_spec(), 0)
    with pytest.raises(BuildError, match="targets"):
        fit_spiking_function(two_term_spec(), x, y[:-1])
    bad = y.copy()
    bad[3] = np.nan
    with pytest.raises(BuildError, match="NaN"):
        fit_spiking_function(two_term_spec(), x, bad)
    with pytest.raises(BuildError, match="term_outputs"):
        fit_spiking_function(two_term_spec(), x, y, term_outputs=[(0,), (1,)])


def test_decoder_hook_output_is_checked():
    from rxspike.nef import Decoders

    def wrong_rows(draft):
        return [
            [Decoders(np.zeros((3, 1)), np.zeros(1), np.zeros(1))] * len(ps) for ps in draft.pieces
        ]

    def one_too_few(draft):
        return [
            [
                Decoders(np.zeros((p.ensemble.n_neurons, 1)), np.zeros(1), np.zeros(1))
                for p in ps[1:]
            ]
            for ps in draft.pieces
        ]

    with pytest.raises(BuildError, match="piece 0: hook decoders must be finite with matrix"):
        build_spiking_function(two_term_spec(), 0, decoders=wrong_rows)
    with pytest.raises(BuildError, match="gave 1 decoders for the 2 pieces of term 'a'"):
        build_spiking_function(two_term_spec(), 0, decoders=one_too_few)


def test_learned_function_saves_and_loads_bit_identically(synthetic, tmp_path):
    data = Transitions(
        synthetic[0][:, :1], synthetic[0][:, 1:], synthetic[1], np.zeros(600, int), {}
    )
    learned = learn_transition(data, two_term_spec(30), seed=2, form="network")
    path = tmp_path / "model.npz"
    save_learned(learned, path)
    again = load_learned(path)
    for a, b in zip(
        [p.ensemble.decoders.matrix for ps in learned.function.pieces for p in ps],
        [p.ensemble.decoders.matrix for ps in again.function.pieces for p in ps],
        strict=True,
    ):
        assert a.tobytes() == b.tobytes()
    assert again.noise.tobytes() == learned.noise.tobytes()
    assert again.meta == learned.meta
    points = synthetic[0][:20]
    assert np.array_equal(
        again.function.evaluate(points).values, learned.function.evaluate(points).values
    )
    # also an ordinary spiking-function file, and Q is the held-out residual covariance
    assert load_spiking_function(path).form == "network"
    _, test = data.split(0.2, 2)
    r = test.next_states - learned.function.evaluate(test.inputs).values
    np.testing.assert_allclose(learned.noise, np.cov(r, rowvar=False).reshape(1, 1), rtol=1e-12)


def mc_env(**kwargs):
    return gym.make(mc.ENV_ID, max_episode_steps=10**6, **kwargs)


def mc_episode(agent, steps, **env_kwargs):
    env = gym.make(mc.ENV_ID, max_episode_steps=steps, **env_kwargs)
    return run_episode(env, agent, steps, hooks=[MountainCarRecord(0.5)], progress=False)


def test_recording_is_seeded_and_saved(tmp_path):
    opts = initial_state_options([-1.2, -0.07], [0.6, 0.07])
    a, b, c = (
        record_transitions(
            mc_env(), 300, s, RandomHold(-3, 3, (2, 5)), episode_steps=30, reset_options=opts
        )
        for s in (4, 4, 5)
    )
    assert np.array_equal(a.states, b.states) and np.array_equal(a.controls, b.controls)
    assert not np.array_equal(a.states, c.states)
    # episodes start from drawn states and the env's own transition links the rows
    starts = np.flatnonzero(np.diff(a.episodes, prepend=-1))
    assert len(starts) == 10 and len(np.unique(a.states[starts, 0])) == 10
    np.testing.assert_allclose(
        a.next_states, mc.physics.transition(a.states, a.controls), rtol=1e-12, atol=1e-15
    )
    # controls are held between 2 and 5 steps within an episode
    changes = np.flatnonzero(np.diff(a.controls[:, 0]) != 0) + 1
    runs = np.diff(np.concatenate([[0], changes, [len(a)]]))
    assert runs.max() <= 5 * 2 and np.median(runs) >= 2
    path = tmp_path / "t.npz"
    save_transitions(a, path)
    again = load_transitions(path)
    assert again.states.tobytes() == a.states.tobytes() and again.meta == a.meta
    assert a.meta["env"] == mc.ENV_ID


def test_recording_rejects_discrete_actions():
    class Discrete(gym.Env):
        observation_space = spaces.Box(-1, 1, (1,))
        action_space = spaces.Discrete(2)

    with pytest.raises(ValueError, match="Box"):
        record_transitions(Discrete(), 10, 0)


def test_coverage_counts_clipped_points_and_fill():
    sf = build_spiking_function(
        SpikingFunctionSpec(
            input_sizes=(1,),
            terms=(Term("t", (0,), lambda x: x[:, 0], (Piece((0.0, 1.0), 10),)),),
            combine=np.eye(1),
        ),
        0,
    )
    x = np.concatenate([np.linspace(0.0, 0.49, 50), [1.5, -0.2, 2.0]])[:, None]
    (cov,) = coverage_report(sf, x).pieces
    assert cov.points == 53 and cov.clipped == 3
    assert cov.fill == pytest.approx(0.5)  # cells of [0, 0.5); clipped points do not fill
    assert cov.data_low[0] == -0.2 and cov.data_high[0] == 2.0


@pytest.mark.slow
def test_coverage_plot_draws_every_population(synthetic, tmp_path):
    pytest.importorskip("matplotlib")
    sf = fit_spiking_function(two_term_spec(20), *synthetic, seed=0, form="direct")
    png = tmp_path / "coverage.png"
    plot_coverage(sf, synthetic[0], png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# --- Mountain Car acceptance (no equation of the env is used to fit) -----------------------


@pytest.fixture(scope="module")
def mc_learned():
    learned, data = record_and_learn(mc.ENV_ID, 5000, 0, form="direct")
    return learned, data


@pytest.mark.slow
def test_structured_mountain_car_error_within_twice_the_built_network(mc_learned):
    learned, data = mc_learned
    _, test = data.split(0.2, 0)
    test = test.subset(np.arange(200))
    built = mc.build_mountain_car(0, form="network")
    r_built = test.next_states - built.evaluate(test.inputs).values
    r_learned = (
        test.next_states - learned.function.with_form("network").evaluate(test.inputs).values
    )
    rmse_built, rmse_learned = (
        np.sqrt(np.mean(r_built[:, 1] ** 2)),
        np.sqrt(np.mean(r_learned[:, 1] ** 2)),
    )
    assert rmse_learned <= 2.0 * rmse_built
    assert learned.meta["n_train"] == 4000 and learned.meta["kind"] == "structured"


@pytest.mark.slow
def test_learned_agent_reaches_goal_like_the_reference(mc_learned):
    learned, _ = mc_learned
    first = {}
    for name, kw in (("reference", {}), ("learned", {"transition": learned.function})):
        agent = mc.mountain_car_agent("reference", **kw)
        first[name] = mc_episode(agent, 30).fields["first_step_at"]
    for threshold in ("0.4", "0.5"):
        assert first["learned"][threshold] is not None
        assert abs(first["learned"][threshold] - first["reference"][threshold]) <= 3
    agent = mc.mountain_car_agent("reference", action_rule="force", transition=learned.function)
    result = mc_episode(agent, 50)
    x, arrived = np.array(result.series["positions"]), result.fields["first_step_at"]["0.5"]
    assert arrived is not None
    assert 0.45 <= x[arrived:].min() and x.max() <= 0.60


@pytest.mark.slow
def test_online_pes_adapts_to_a_stronger_engine(mc_learned):
    learned, _ = mc_learned
    online = OnlineTransition(learned.function, learning_rate=1e-5)
    agent = OnlineLearningAgent(mc.mountain_car_agent("reference", transition=online), online)
    nodes = [*agent.planner.transitions, agent.filter.transition]
    result = mc_episode(agent, 40, force_limit=1.25 * 0.04)
    assert result.fields["first_step_at"]["0.5"] is not None
    # the fixed model's errors on the same transitions
    states = np.array([result.initial_observation, *result.observations])
    fixed = OnlineTransition(learned.function, learning_rate=0.0)
    for s, u, s1 in zip(states[:-1], result.actions, states[1:], strict=True):
        fixed.update(s, u, s1)
    assert online.rmse()[1] <= 0.5 * fixed.rmse()[1]
    # no graph was rebuilt: the same nodes evaluate the adapted function
    assert [*agent.planner.transitions, agent.filter.transition] == nodes
    assert all(n.function is online.function for n in nodes) and len(online.errors) == 40


# --- a second task, not the Mountain Car ---------------------------------------------------


class BumpyRoad(gym.Env):
    """1-d: x' = x + 0.1 tanh(u) + 0.04 sin(3x); actions in [-2, 2] (clipped)."""

    observation_space = spaces.Box(-np.inf, np.inf, (1,), np.float64)
    action_space = spaces.Box(-2.0, 2.0, (1,), np.float64)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = np.array((options or {}).get("initial_state", [-1.0]), dtype=float)
        return self.x.copy(), {}

    def step(self, action):
        u = np.clip(np.asarray(action, dtype=float).reshape(1), -2.0, 2.0)
        self.x = self.x + 0.1 * np.tanh(u) + 0.04 * np.sin(3 * self.x)
        return self.x.copy(), -float((self.x[0] - 1.0) ** 2), False, False, {}


def test_second_task_learned_unstructured_and_driven_to_goal():
    env = BumpyRoad()
    data = record_transitions(
        env,
        1500,
        0,
        RandomHold(-2, 2, (1, 5)),
        episode_steps=30,
        reset_options=initial_state_options([-1.5], [1.5]),
    )
    learned = learn_transition(data, None, 0, form="direct", n_neurons=200)
    grid = np.column_stack([np.linspace(-1.4, 1.4, 30), np.linspace(-1.9, 1.9, 30)])
    true_next = grid[:, :1] + 0.1 * np.tanh(grid[:, 1:]) + 0.04 * np.sin(3 * grid[:, :1])
    # within 5% of the increment's range (0.28): the ridge (reg 0.1) dominates the error
    assert np.sqrt(np.mean((rate_values(learned.function, grid) - true_next) ** 2)) < 0.014
    agent = learned_agent(learned, goal=[1.0], horizon=10)
    obs, _ = env.reset(options={"initial_state": [-1.0]})
    agent.reset(obs)
    xs = []
    for _ in range(40):
        u = np.clip(agent.act(), -2.0, 2.0)
        obs, *_ = env.step(u)
        agent.observe(obs, control=u)
        xs.append(obs[0])
    assert abs(xs[-1] - 1.0) < 0.05 and min(abs(np.array(xs[-10:]) - 1.0)) < 0.05


@pytest.mark.slow
def test_cli_learn_then_plan(tmp_path, capsys):
    model, out = tmp_path / "m.npz", tmp_path / "out.json"
    args = ["learn", "--env", mc.ENV_ID, "--transitions", "1000", "--seed", "0"]
    assert main([*args, "--out", str(model), "--form", "direct", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["kind"] == "structured" and summary["n_train"] == 800
    assert len(summary["held_out_rmse"]) == 2 and max(summary["held_out_rmse"]) < 5e-3
    assert [c["term"] for c in summary["coverage"]] == ["gravity", "gravity", "friction", "engine"]
    steps = ["--steps", "22", "--no-progress"]
    assert main(["mountain-car", "--transition", str(model), *steps, "--json-out", str(out)]) == 0
    record = json.loads(out.read_text())
    assert record["first_step_at"]["0.4"] <= 22
    assert record["transition"] == {"kind": "learned", "form": "direct", "seed": 0}
    assert "learned" in capsys.readouterr().out
    # errors name the problem
    assert main([*args, "--out", str(model), "--env", "NoSuchEnv-v0"]) == 2
    assert "NoSuchEnv-v0" in capsys.readouterr().err
    assert main(["learn", "--env", "Pendulum-v1", "--out", str(model), "--structured"]) == 2
    assert "no structured form" in capsys.readouterr().err
    assert main(["mountain-car", "--transition", str(tmp_path / "missing.npz")]) == 2
    assert "cannot load" in capsys.readouterr().err


def test_coverage_plot_labels_both_axes_of_every_panel(synthetic):
    pytest.importorskip("matplotlib")
    from rxspike.learning.coverage import _coverage_figure

    sf = fit_spiking_function(two_term_spec(20), *synthetic, seed=0, form="direct")
    fig = _coverage_figure(sf, synthetic[0])
    assert len(fig.axes) == sum(len(p) for p in sf.pieces)
    for ax in fig.axes:
        assert ax.get_xlabel().startswith("input ") and ax.get_ylabel()
    # every term has one input: each panel is a histogram of the points its population sees
    # (the counts of the coverage report), labelled as such
    pieces = coverage_report(sf, synthetic[0]).pieces
    for ax, piece in zip(fig.axes, pieces, strict=True):
        assert ax.get_title() == f"{piece.term}[{piece.piece}]"
        assert ax.get_ylabel() == "points per bin"
        assert sum(p.get_height() for p in ax.containers[0]) == piece.points
