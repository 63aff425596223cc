"""The active-inference agent: its messages against an independent numpy oracle, and the
paper's Mountain Car experiment (acceptance runs of issue 6)."""

from __future__ import annotations

import dataclasses
import functools

import gymnasium as gym
import numpy as np
import pytest

import rxspike.mountain_car  # noqa: F401  (registers the environment)
from rxspike.agent import (
    Action,
    ActiveInferenceAgent,
    ExpectedEffect,
    GoalSchedule,
    StateSpaceModel,
    run_episode,
)
from rxspike.gaussian import Gaussian
from rxspike.mountain_car import mountain_car_agent
from rxspike.mountain_car.experiment import NaiveController, run_mountain_car


# --- an independent oracle: textbook UT + Gaussian BP along the planning chain -----------------
def _physics(z: np.ndarray) -> np.ndarray:
    """The paper's g on rows (x, v, u), written out here independently of rxspike."""
    x, v, u = z[:, 0], z[:, 1], z[:, 2]
    q = 1 + 5 * x**2
    fg = np.where(x < 0, -0.05 * (2 * x + 1), -0.05 * (q**-0.5 + x**2 * q**-1.5 + x**4 / 16))
    v2 = v + fg - 0.1 * v + 0.04 * np.tanh(u)
    return np.stack([x + v2, v2], axis=1)


def _ut(m: np.ndarray, V: np.ndarray, f) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """alpha = 1, beta = 2, kappa = 0: points m +- sqrt(d) L, weights 0 (centre) and 1/(2d)."""
    d = m.size
    s = np.sqrt(np.diag(V))
    s[s == 0] = 1.0
    L = np.linalg.cholesky(V / np.outer(s, s) + 1e-300 * np.eye(d)) * s[:, None] * np.sqrt(d)
    pts = np.vstack([m, m + L.T, m - L.T])
    wm = np.r_[0.0, np.full(2 * d, 1 / (2 * d))]
    wc = wm.copy()
    wc[0] += 2.0
    Y = f(pts)
    my = wm @ Y
    Vy = (wc * (Y - my).T) @ (Y - my)
    C = (wc * (pts - m).T) @ (Y - my)
    return my, Vy, C


def _oracle_plan(m0, V0, t, T, goal, Q=1e-4, R=1e-4):
    """q(u_1..T) by one forward and one backward sweep (exact BP on the chain, UT at g)."""
    gm = np.array([goal, 0.0])
    variances = [1e-8 if t + k >= T else 1e8 for k in range(1, T + 1)]
    fw, ms, Vs = [], m0, V0
    for k in range(T):
        mz, Vz = np.r_[ms, 0.0], np.zeros((3, 3))
        Vz[:2, :2], Vz[2, 2] = Vs, 1e12
        my, Vy, C = _ut(mz, Vz, _physics)
        fw.append((mz, Vz, my, Vy, C))
        Vf, Vg = Vy + Q * np.eye(2), (variances[k] + R) * np.eye(2)
        K = Vf @ np.linalg.inv(Vf + Vg)
        ms, Vs = my + K @ (gm - my), Vf - K @ Vf
    controls = [None] * T
    mb, Vb = gm, (variances[-1] + R) * np.eye(2)
    for k in range(T - 1, -1, -1):
        mz, Vz, my, Vy, C = fw[k]
        K = C @ np.linalg.inv(Vy + Vb + Q * np.eye(2))
        mzp, Vzp = mz + K @ (mb - my), Vz - K @ C.T
        controls[k] = (mzp[2], Vzp[2, 2])
        if k == 0:
            break
        Wm, Wf = np.linalg.inv(Vzp[:2, :2]), np.linalg.inv(Vz[:2, :2])
        Wg = np.eye(2) / (variances[k - 1] + R)
        W = Wm - Wf + Wg
        Vb = np.linalg.inv(W)
        mb = Vb @ (Wm @ mzp[:2] - Wf @ mz[:2] + Wg @ gm)
    return controls


@pytest.mark.slow
@pytest.mark.parametrize(
    ("mean", "var", "t"),
    [((-0.5, 0.0), 1e-12, 0), ((-0.9, -0.02), 5e-5, 7), ((0.2, 0.03), 5e-5, 15)],
)
def test_planning_graph_matches_numpy_oracle(mean, var, t):
    agent = mountain_car_agent("reference", horizon=20, goal=0.5)
    agent.reset()
    agent.belief = Gaussian(np.array(mean), var * np.eye(2))
    agent.t = t
    controls = agent.plan()
    oracle = _oracle_plan(np.array(mean), var * np.eye(2), t, 20, 0.5)
    # the first control is what the agent executes: the oracle's UT and BP are exact algebra
    m1, v1 = oracle[0]
    assert controls[0].mean[0] == pytest.approx(m1, rel=1e-6)
    assert controls[0].cov[0, 0] == pytest.approx(v1, rel=1e-6)
    for q, (m, v) in zip(controls[1:], oracle[1:], strict=True):
        assert q.mean[0] == pytest.approx(m, rel=1e-5, abs=1e-3 * np.sqrt(v))


def test_state_filter_matches_numpy_ukf_step():
    agent = mountain_car_agent("reference")
    agent.reset()
    belief = Gaussian(np.array([-0.4, 0.01]), np.array([[2e-4, 5e-5], [5e-5, 1e-4]]))
    u, y = 0.7, np.array([-0.38, 0.015])
    post = agent.filter.update(belief, np.array([u]), y)
    mz, Vz = np.r_[belief.mean, u], np.zeros((3, 3))
    Vz[:2, :2] = belief.cov
    my, Vy, _ = _ut(mz, Vz, _physics)
    P = Vy + 1e-4 * np.eye(2)
    K = P @ np.linalg.inv(P + 1e-4 * np.eye(2))
    np.testing.assert_allclose(post.mean, my + K @ (y - my), rtol=1e-9)
    np.testing.assert_allclose(post.cov, P - K @ P, rtol=1e-8)


def test_planning_graph_is_built_once_and_evaluates_g_once_per_slice():
    agent = mountain_car_agent("reference", horizon=10)
    agent.reset()
    graph = agent.planner.graph
    agent.act()
    assert agent.planner.evaluations == 10  # forward and backward share the evaluations
    agent.act()  # the same belief again: every message is unchanged, nothing is recomputed
    assert agent.planner.evaluations == 10
    agent.observe(np.array([-0.49, 0.01]))
    agent.act()
    assert agent.planner.graph is graph
    assert agent.planner.evaluations == 20


def _episode(controller, steps=100, seed=0, obs_noise=None):
    return run_mountain_car(controller, steps, goal=0.5, obs_noise=obs_noise, progress=False,
                            seed=seed)


def _swings_left_first(result, below=-0.9):
    x = np.array(result.series["positions"])
    first = result.fields["first_step_at"]["0.4"]
    return x[: first - 1].min() <= below


@pytest.fixture(scope="module")
def reference_run():
    return _episode(mountain_car_agent("reference", horizon=20, goal=0.5))


@pytest.mark.slow
def test_reference_agent_solves_mountain_car(reference_run):
    r = reference_run
    assert r.fields["first_step_at"]["0.4"] is not None and r.fields["first_step_at"]["0.4"] <= 22
    assert r.fields["first_step_at"]["0.5"] is not None and r.fields["first_step_at"]["0.5"] <= 24
    assert _swings_left_first(r)
    assert max(abs(f) for f in r.series["forces"]) <= 0.04


@pytest.mark.slow
def test_spiking_agent_matches_reference(reference_run):
    agent = mountain_car_agent("spiking", horizon=20, goal=0.5, seed=0)
    assert agent.model.transition.form == "network"  # the paper's P -> Q construction
    # both thresholds fall within 3 steps of the reference's (19 / 20): 30 steps are enough
    r = _episode(agent, steps=30)
    for key in ("0.4", "0.5"):
        assert r.fields["first_step_at"][key] is not None
        assert abs(r.fields["first_step_at"][key] - reference_run.fields["first_step_at"][key]) <= 3
    assert _swings_left_first(r)
    assert max(abs(f) for f in r.series["forces"]) <= 0.04


def test_naive_policy_never_reaches_goal():
    r = _episode(NaiveController())
    assert r.fields["max_position"] < 0.3


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["reference", "spiking"])
def test_force_rule_reaches_and_holds_goal(kind):
    r = _episode(mountain_car_agent(kind, action_rule="force"))
    assert r.fields["first_step_at"]["0.5"] is not None and r.fields["first_step_at"]["0.5"] <= 26
    assert 0.45 <= r.fields["final_position"] <= 0.60


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["reference", "spiking"])
def test_long_horizon_reaches_goal(kind):
    r = _episode(mountain_car_agent(kind, horizon=50), steps=55)
    assert r.fields["first_step_at"]["0.5"] is not None and r.fields["first_step_at"]["0.5"] <= 53


@functools.cache
def _seed0_agent(kind):
    """One agent per kind for the seeded episodes below (each episode resets it)."""
    return mountain_car_agent(kind, seed=0)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(10))
@pytest.mark.parametrize("kind", ["reference", "spiking"])
def test_noisy_observations_all_seeds_reach_goal(kind, seed):
    r = _episode(_seed0_agent(kind), steps=30, obs_noise=1e-4, seed=seed)
    assert r.fields["first_step_at"]["0.4"] is not None


@pytest.mark.slow
def test_spikes_stream_yields_a_planning_wave():
    agent = mountain_car_agent("spiking", seed=0)
    agent.reset()
    nodes = agent.planner.transitions
    got = []
    subs = [node.spikes.subscribe(got.append) for node in nodes]
    agent.act()  # one planning wave: every slice's node evaluates
    for sub in subs:
        sub.dispose()
    assert {b.node for b in got} == {node.name for node in nodes}
    assert {b.population for b in got} >= {"output", "engine[0]"}
    assert all(len(b) > 0 and 0 <= b.point < 7 for b in got)
    assert agent.clipped["engine[0]"] > 0  # the control sigma points at +-1.7e6 are clipped


@pytest.mark.slow
def test_same_seed_same_actions():
    a = _episode(mountain_car_agent("spiking", seed=3), steps=15)
    b = _episode(mountain_car_agent("spiking", seed=3), steps=15)
    assert a.actions == b.actions


# --- the agent is generic: another gymnasium control task, the user's own model ----------------
class _PointMass(gym.Env):
    """A user's environment (not rxspike's): a damped point mass with a bounded thruster."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float64)
    action_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float64)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s = np.array([0.0, 0.0])
        return self.s.copy(), {}

    def step(self, action):
        x, v = self.s
        v = 0.9 * v + 0.05 * np.tanh(float(action[0]))
        self.s = np.array([x + v, v])
        return self.s.copy(), -abs(self.s[0] - 1.0), False, False, {}


def _point_mass(s, u):
    v = 0.9 * s[1] + 0.05 * np.tanh(u[0])
    return np.array([s[0] + v, v])


def _point_mass_agent(goal=None, horizon=10, **kw):
    model = StateSpaceModel(
        _point_mass, state_dim=2, control_dim=1, transition_noise=1e-6, observation_noise=1e-6
    )
    if goal is None:
        goal = GoalSchedule(mean=[1.0, 0.0], far_variance=1e4, near_variance=1e-2, deadline=15)
    return ActiveInferenceAgent(
        model,
        goal,
        initial_belief=Gaussian([0.0, 0.0], 1e-8 * np.eye(2)),
        horizon=horizon,
        control_prior=Gaussian([0.0], [[4.0]]),
        **kw,
    )


def test_agent_drives_a_user_defined_gymnasium_task():
    agent = _point_mass_agent()
    env = _PointMass()
    obs, _ = env.reset(seed=0)
    agent.reset(obs)
    positions = []
    for _ in range(40):
        action = agent.act()
        obs, *_ = env.step(action)
        agent.observe(obs)
        positions.append(obs[0])
    assert np.all(np.abs(np.array(positions[-10:]) - 1.0) < 0.03)
    assert abs(obs[1]) < 0.02


class _ThrustEnv(_PointMass):
    """The same mass, but the env takes the thrust itself (in [-0.05, 0.05]), not ``u``."""

    action_space = gym.spaces.Box(-0.05, 0.05, (1,), np.float64)

    def step(self, action):
        thrust = float(np.clip(action[0], -0.05, 0.05))
        x, v = self.s
        v = 0.9 * v + thrust
        self.s = np.array([x + v, v])
        return self.s.copy(), -abs(self.s[0] - 1.0), False, False, {}


def _thrust_rule():
    return ExpectedEffect(
        lambda u: 0.05 * np.tanh(u),
        lambda f: np.arctanh(np.clip(np.asarray(f) / 0.05, -1 + 1e-12, 1 - 1e-12)),
        env_units=True,
    )


def test_expected_effect_in_env_units_matches_monte_carlo():
    rule = _thrust_rule()
    q_u = Gaussian([0.3], [[2.0]])
    samples = np.random.default_rng(0).normal(0.3, np.sqrt(2.0), 400_000)
    expected = np.mean(0.05 * np.tanh(samples))  # oracle: Monte Carlo, std error ~5e-5 * 0.05
    decided = rule(q_u)
    assert isinstance(decided, Action)
    assert decided.env[0] == pytest.approx(expected, abs=1e-4 * 0.05 * 5)
    assert 0.05 * np.tanh(decided.control[0]) == pytest.approx(decided.env[0], rel=1e-12)


def test_act_returns_the_env_action_and_observe_uses_the_executed_control():
    """The loop ``a = act(); obs = env.step(a); observe(obs)`` in env units reaches x = 1."""
    agent = _point_mass_agent(action_rule=_thrust_rule())
    result = run_episode(_ThrustEnv(), agent, 40, progress=False, seed=0)
    thrust = np.array(result.actions)[:, 0]
    assert np.all(np.abs(thrust) <= 0.05)  # env units: a thrust, never a raw control u
    positions = np.array(result.observations)[:, 0]
    assert np.all(np.abs(positions[-10:] - 1.0) < 0.03)
    # the filter was told the control that produced the thrust: its belief tracks the state
    assert agent.belief.mean[0] == pytest.approx(positions[-1], abs=1e-3)


def _first_control(agent, belief, t):
    return agent.planner.plan(belief, t)[0]


def test_reset_with_a_belief_reuses_the_graphs():
    agent = _point_mass_agent()
    graphs = (agent.planner.graph, agent.filter.graph)
    agent.reset(np.zeros(2))
    agent.act()
    agent.observe(np.array([0.01, 0.01]))
    belief = Gaussian([0.4, -0.02], 1e-4 * np.eye(2))
    agent.reset(np.zeros(2), belief=belief)
    assert agent.t == 0 and agent.belief is belief
    mine = agent.act()
    fresh = _point_mass_agent()
    fresh.initial_belief = belief
    fresh.reset()
    np.testing.assert_allclose(mine, fresh.act(), rtol=1e-12)
    assert (agent.planner.graph, agent.filter.graph) == graphs
    agent.reset(np.zeros(2))  # without a belief: the initial belief again
    assert agent.belief is agent.initial_belief
    with pytest.raises(Exception, match="dimension"):
        agent.reset(np.zeros(2), belief=Gaussian([0.0], [[1.0]]))


def test_goal_and_deadline_change_between_episodes():
    agent = _point_mass_agent()
    graph = agent.planner.graph
    new_goal = GoalSchedule(mean=[-0.5, 0.0], far_variance=1e4, near_variance=1e-2, deadline=8)
    agent.set_goal(new_goal)
    agent.reset()
    mine = agent.act()
    fresh = _point_mass_agent(goal=new_goal)
    fresh.reset()
    np.testing.assert_allclose(mine, fresh.act(), rtol=1e-12)
    assert mine[0] < 0  # towards the new goal
    agent.set_goal(dataclasses.replace(new_goal, deadline=20))
    assert agent.goal.deadline == 20 and agent.planner.graph is graph
    with pytest.raises(Exception, match="goal mean"):
        agent.set_goal(GoalSchedule(mean=[1.0, 0.0, 0.0]))


def test_goal_schedule_margin_shrinks_the_horizon():
    goal = GoalSchedule(mean=[1.0, 0.0], far_variance=1e4, near_variance=1e-2, deadline=12,
                        margin=1)
    # at t = 8 the horizon covers steps 9..18; tight exactly for 12 <= step <= 13
    expected = [1e4] * 3 + [1e-2] * 2 + [1e4] * 5
    np.testing.assert_array_equal(goal.variances(8, 10), expected)
    with pytest.raises(Exception, match="margin"):
        GoalSchedule(mean=[0.0], margin=-1)


def test_shrinking_horizon_plans_like_a_graph_that_ends_at_the_deadline():
    """Oracle: a fresh agent whose horizon ends at deadline + margin (no extra slices)."""
    deadline, t = 12, 8
    goal = GoalSchedule(mean=[1.0, 0.0], far_variance=1e4, near_variance=1e-2,
                        deadline=deadline, margin=0)
    long = _point_mass_agent(goal=goal, horizon=10)
    short = _point_mass_agent(goal=dataclasses.replace(goal, margin=None),
                              horizon=deadline - t)
    belief = Gaussian([0.5, 0.05], 1e-6 * np.eye(2))
    q_long = _first_control(long, belief, t)
    q_short = _first_control(short, belief, t)
    # the steps after the deadline only carry the broad goal: they barely move q(u_{t+1})
    assert q_long.mean[0] == pytest.approx(q_short.mean[0], rel=2e-2)
    tight = _point_mass_agent(goal=dataclasses.replace(goal, margin=None), horizon=10)
    assert abs(_first_control(tight, belief, t).mean[0] - q_short.mean[0]) > 10 * abs(
        q_long.mean[0] - q_short.mean[0]
    )


def test_state_filter_returns_an_unchanged_posterior():
    """A filter at its fixed point (same belief, action and observation) still answers."""
    agent = mountain_car_agent("reference")
    agent.reset()
    belief = Gaussian(np.array([-0.4, 0.01]), 1e-4 * np.eye(2))
    first = agent.filter.update(belief, np.array([0.3]), np.array([-0.38, 0.02]))
    second = agent.filter.update(belief, np.array([0.3]), np.array([-0.38, 0.02]))
    assert second.allclose(first, rtol=1e-12)
