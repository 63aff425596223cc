"""Tests of the Mountain Car parking environment and its numpy renderer."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from rxspike.mountain_car import ENV_ID, MountainCarParkingEnv, register_envs
from rxspike.mountain_car.experiment import NaiveController, run_mountain_car
from rxspike.mountain_car.physics import transition
from rxspike.mountain_car.render import CAR_COLOR, PLAN_COLOR, render_frame


def paper_step(x: float, v: float, u: float) -> tuple[float, float]:
    """The paper's equations written out independently of rxspike (oracle)."""
    if x < 0:
        fg = -0.05 * (2 * x + 1)
    else:
        fg = -0.05 * ((1 + 5 * x**2) ** -0.5 + x**2 * (1 + 5 * x**2) ** -1.5 + x**4 / 16)
    v_new = v + fg - 0.1 * v + 0.04 * np.tanh(u)
    return x + v_new, v_new


def rollout(u: float, steps: int, x: float = -0.5, v: float = 0.0) -> np.ndarray:
    xs = []
    for _ in range(steps):
        x, v = paper_step(x, v, u)
        xs.append(x)
    return np.array(xs)


@pytest.fixture(autouse=True)
def _registered() -> None:
    register_envs()


@pytest.mark.parametrize(
    "kwargs", [{}, {"render_mode": "rgb_array"}, {"obs_noise": 1e-4}], ids=["plain", "rgb", "noise"]
)
def test_check_env_passes(kwargs: dict) -> None:
    env = gym.make(ENV_ID, **kwargs)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    # The only remark allowed is the generic advice to normalise Box action spaces to [-1, 1],
    # which does not apply to a raw control u (see the module docstring).
    remarks = [str(w.message) for w in caught if "For Box action spaces" not in str(w.message)]
    assert remarks == []
    env.close()


def test_register_is_idempotent_and_truncates_at_100() -> None:
    register_envs()
    register_envs()
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    flags = [env.step(np.array([100.0]))[2:4] for _ in range(100)]
    assert all(not term and not trunc for term, trunc in flags[:-1])
    assert flags[-1] == (False, True)
    assert gym.spec(ENV_ID).max_episode_steps == 100


def test_step_equals_model_transition_and_paper_equations() -> None:
    rng = np.random.default_rng(1)
    env = MountainCarParkingEnv()
    for _ in range(50):
        s = np.array([rng.uniform(-1.6, 1.0), rng.uniform(-0.1, 0.1)])
        u = float(rng.normal(scale=3.0))
        obs0, _ = env.reset(options={"initial_state": s})
        np.testing.assert_array_equal(obs0, s)
        obs, reward, terminated, truncated, info = env.step(np.array([u]))
        np.testing.assert_array_equal(obs, transition(s, u))
        np.testing.assert_allclose(obs, paper_step(s[0], s[1], u), rtol=0, atol=1e-14)
        np.testing.assert_array_equal(info["state"], obs)
        assert info["engine_force"] == pytest.approx(0.04 * np.tanh(u), abs=1e-15)
        assert info["action"] == u
        assert reward == pytest.approx(-((obs[0] - 0.5) ** 2))
        assert not terminated and not truncated


def test_start_state_and_scalar_action() -> None:
    env = MountainCarParkingEnv()
    obs, info = env.reset(seed=0)
    np.testing.assert_array_equal(obs, [-0.5, 0.0])
    assert info["position"] == -0.5 and info["velocity"] == 0.0
    obs, *_ = env.step(5.0)
    np.testing.assert_allclose(obs, paper_step(-0.5, 0.0, 5.0), atol=1e-15)


def test_naive_policy_fails_like_the_physics() -> None:
    expected = rollout(100.0, 100)
    result = run_mountain_car(NaiveController(), 100, progress=False, seed=0)
    x = np.array(result.series["positions"])
    assert len(x) == 100
    np.testing.assert_allclose(x, expected, rtol=0, atol=1e-12)
    assert x.max() < 0.3
    assert result.fields["max_position"] == pytest.approx(expected.max(), abs=1e-12)
    assert int(np.argmax(x)) + 1 == int(np.argmax(expected)) + 1 == 13
    assert result.fields["max_position"] == pytest.approx(0.231, abs=5e-4)
    assert result.fields["first_step_at"] == {"0.4": None, "0.5": None}
    np.testing.assert_allclose(result.series["forces"], 0.04 * np.tanh(100.0))
    assert abs(x[-1] - (-0.10)) < 0.01  # settles near -0.10 (feasibility study)


def test_terminate_at_goal_option() -> None:
    env = MountainCarParkingEnv(terminate_at_goal=True, goal=0.5)
    env.reset(options={"initial_state": (0.6, 0.0)})
    assert env.step(np.array([100.0]))[2] is True
    env.reset()
    assert env.step(np.array([100.0]))[2] is False


def test_noise_is_seeded_and_has_the_given_variance() -> None:
    def observations(seed: int, n: int = 50) -> np.ndarray:
        env = gym.make(ENV_ID, obs_noise=1e-4, max_episode_steps=n)
        out = [env.reset(seed=seed)[0]]
        out += [env.step(np.array([100.0]))[0] for _ in range(n)]
        return np.array(out)

    a, b, c = observations(7), observations(7), observations(8)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)

    env = MountainCarParkingEnv(obs_noise=1e-4)
    env.reset(seed=3)
    errors = []
    for k in range(4000):
        obs, *_, info = env.step(np.array([np.sin(k / 7.0)]))
        errors.append(obs - info["state"])
    errors = np.array(errors)
    # sample variance of 4000 normal draws: relative std about sqrt(2/4000) = 2.2 %
    np.testing.assert_allclose(errors.var(axis=0), 1e-4, rtol=0.1)
    np.testing.assert_allclose(errors.mean(axis=0), 0.0, atol=4 * 1e-2 / np.sqrt(4000))
    assert abs(np.corrcoef(errors.T)[0, 1]) < 0.1


def test_no_noise_gives_exact_state() -> None:
    for noise in (None, 0.0):
        env = MountainCarParkingEnv(obs_noise=noise)
        env.reset(seed=0)
        obs, *_, info = env.step(np.array([1.0]))
        np.testing.assert_array_equal(obs, info["state"])


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"obs_noise": -1e-4}, "obs_noise"),
        ({"obs_noise": float("nan")}, "obs_noise"),
        ({"goal": float("inf")}, "goal"),
        ({"initial_state": (0.0,)}, "initial_state"),
        ({"render_mode": "human"}, "render_mode"),
    ],
)
def test_bad_parameters_are_named(kwargs: dict, word: str) -> None:
    with pytest.raises(ValueError, match=word):
        MountainCarParkingEnv(**kwargs)


def test_bad_actions_are_rejected() -> None:
    env = MountainCarParkingEnv()
    env.reset()
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan]))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.array([1.0, 2.0]))


def _car_centroid(img: np.ndarray) -> tuple[float, float]:
    rows, cols = np.nonzero(np.all(img == CAR_COLOR, axis=-1))
    assert rows.size > 100  # a disc of radius 10 px
    return float(cols.mean()), float(rows.mean())


@pytest.mark.parametrize("x", [-1.5, -0.5, 0.0, 0.5, 1.2])
def test_render_puts_the_car_at_its_column(x: float) -> None:
    env = gym.make(ENV_ID, render_mode="rgb_array")
    env.reset(options={"initial_state": (x, 0.0)})
    img = env.render()
    assert img.shape == (400, 600, 3) and img.dtype == np.uint8
    col, _ = _car_centroid(img)
    # documented layout: x in [-2, 2] spans the columns [20, 579]
    assert col == pytest.approx(20 + (x + 2) / 4 * 559, abs=1.0)
    # the car sits on the surface: the ground colour is just below its lowest pixel
    column = img[:, round(col)]
    lowest = np.nonzero(np.all(column == CAR_COLOR, axis=-1))[0].max()
    assert not np.all(column[lowest + 4] == (225, 238, 250))  # no sky below the car


def test_render_moves_with_the_car_and_draws_the_plan() -> None:
    env = MountainCarParkingEnv(render_mode="rgb_array")
    env.reset()
    img0 = env.render()
    assert not np.any(np.all(img0 == PLAN_COLOR, axis=-1))
    env.set_plan([-1.0, 0.0, 1.0])
    dots = np.all(env.render() == PLAN_COLOR, axis=-1)
    dot_cols = np.nonzero(dots)[1]
    for x in (-1.0, 0.0, 1.0):
        assert np.any(np.abs(dot_cols - (20 + (x + 2) / 4 * 559)) < 3)
    env.step(np.array([100.0]))
    moved = env.render()
    assert _car_centroid(moved)[0] > _car_centroid(img0)[0]
    env.reset()
    assert not np.any(np.all(env.render() == PLAN_COLOR, axis=-1))  # reset clears the plan
    assert MountainCarParkingEnv().render() is None


def test_render_frame_rejects_nan() -> None:
    with pytest.raises(ValueError, match="position"):
        render_frame(float("nan"))
    with pytest.raises(ValueError, match="plan"):
        render_frame(0.0, plan=[0.1, float("nan")])


@pytest.mark.slow
def test_fresh_interpreter_makes_the_env_by_module_prefix_and_rxspike_stays_light() -> None:
    """`import rxspike` does not import gymnasium; gymnasium.make with the module prefix
    registers the env without a prior import of rxspike.mountain_car."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "import rxspike\n"
        "assert 'gymnasium' not in sys.modules, 'import rxspike imported gymnasium'\n"
        "import gymnasium as gym\n"
        "env = gym.make('rxspike.mountain_car:rxspike/MountainCarParking-v0', goal=0.4)\n"
        "obs, _ = env.reset(seed=0)\n"
        "print(env.unwrapped.goal, obs.tolist())\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["0.4", "[-0.5,", "0.0]"]
