"""Eight graphs stepped concurrently in eight threads give bitwise the same messages, spikes
and actions as the same eight stepped one after the other (as Dask's threaded workers do).

Each job builds its own graphs with parameters of its own (new ``Q`` arrays, so that a cache
keyed by object identity would see ids freed and reused across threads) and shares what a
program shares: two built spiking networks (their numba kernels and cached read-out plans)
and the module-level caches. Recorded and compared bit for bit: every Kalman posterior, every
traced message of both agent graphs (edge, direction, node, form, mean, variance, log det,
step, wave), every traced spike (population, neuron, time, batch, step) and every action;
sequence numbers, evaluation ids and wall-clock stamps are left out. BLAS runs on one thread
(threadpoolctl), as on a Dask worker: another thread count changes the last bits of a
least-squares solve.
"""

from __future__ import annotations

import threading

import gymnasium as gym
import numpy as np
import pytest
from reactivex.subject import Subject

from rxspike.gaussian import Gaussian
from rxspike.models.operators import kalman_filter
from rxspike.mountain_car import ENV_ID, build_mountain_car, mountain_car_agent
from rxspike.tracing import Tracer
from rxspike.tracing.events import MessageEvent, SpikeBatch
from rxspike.tracing.tracer import MemorySink

threadpoolctl = pytest.importorskip("threadpoolctl")

THREADS = 8


def kalman_job(k: int) -> list[bytes]:
    theta = np.pi / (10 + k)
    A = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    Q = (0.05 + 0.01 * k) * np.eye(2)  # a new array per job: its id may be reused later
    ys = np.random.default_rng(k).normal(0.0, 3.0, (150, 2))
    out: list[bytes] = []
    subject: Subject = Subject()
    subject.pipe(
        kalman_filter(A, Q, np.eye(2), 2.0 * np.eye(2), Gaussian(np.zeros(2), np.eye(2)))
    ).subscribe(lambda g: out.append(g.mean.tobytes() + g.cov.tobytes()))
    for y in ys:
        subject.on_next(y)
    return out


def event_key(record: object) -> tuple:
    """A traced record without its ids and wall-clock stamp."""
    if isinstance(record, MessageEvent):
        return (
            "m",
            record.edge,
            record.direction,
            record.node,
            record.dim,
            record.form,
            record.mean,
            record.var,
            record.logdet,
            record.step,
            record.wave,
        )
    if isinstance(record, SpikeBatch):
        return (
            "s",
            record.population,
            record.neurons.tobytes(),
            record.times.tobytes(),
            record.batch,
            record.step,
        )
    return ("other", type(record).__name__)


def agent_job(k: int, transitions: list) -> tuple[list[bytes], list[tuple]]:
    agent = mountain_car_agent(
        "spiking",
        horizon=3,
        goal=0.5,
        transition=transitions[k % len(transitions)],
        transition_noise=1e-4 * (1 + k / 8),
    )
    sink = MemorySink()
    tracer = Tracer(sink)
    agent.set_tracer(tracer)
    env = gym.make(ENV_ID, goal=0.5, max_episode_steps=10)
    obs, _ = env.reset(seed=k)
    agent.reset(obs)
    actions = []
    for _ in range(2):
        action = agent.act()
        actions.append(np.asarray(action).tobytes())
        obs, *_ = env.step(action)
        agent.observe(obs)
    agent.dispose()
    tracer.close()
    return actions, [event_key(r) for r in sink.records]


def job(k: int, transitions: list) -> dict:
    actions, events = agent_job(k, transitions)
    return {"kalman": kalman_job(k), "actions": actions, "events": events}


@pytest.mark.slow
def test_eight_threads_step_graphs_bitwise_as_serially():
    with threadpoolctl.threadpool_limits(limits=1, user_api="blas"):
        transitions = [build_mountain_car(seed=s) for s in (0, 1)]
        serial = [job(k, transitions) for k in range(THREADS)]
        results: dict[int, dict] = {}
        errors: list[BaseException] = []
        barrier = threading.Barrier(THREADS)

        def run(k: int) -> None:
            try:
                barrier.wait()
                results[k] = job(k, transitions)
            except BaseException as exc:  # reported below, not lost in the thread
                errors.append(exc)

        threads = [threading.Thread(target=run, args=(k,)) for k in range(THREADS)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=300)
    assert not errors, errors
    assert sorted(results) == list(range(THREADS))
    for k in range(THREADS):
        assert results[k]["actions"] == serial[k]["actions"], f"job {k}: actions differ"
        assert results[k]["kalman"] == serial[k]["kalman"], f"job {k}: Kalman posteriors differ"
        assert results[k]["events"] == serial[k]["events"], f"job {k}: traced events differ"
    # the jobs differ from each other (their parameters are their own) and they spiked
    assert len({tuple(r["actions"]) for r in serial}) > 1
    assert len({tuple(r["kalman"]) for r in serial}) == THREADS
    assert all(any(e[0] == "s" for e in r["events"]) for r in serial)
