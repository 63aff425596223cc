"""The agent that plans with a transition from a file (``rxspike mountain-car --transition``)
says which kind of file it was given."""

from __future__ import annotations

import numpy as np

from rxspike.mountain_car import build_mountain_car
from rxspike.mountain_car.learning import learned_controller
from rxspike.spiking import save_spiking_function


def test_a_saved_spiking_function_is_not_called_learned(tmp_path):
    g = build_mountain_car(seed=1, form="direct")
    path = tmp_path / "g.npz"
    save_spiking_function(g, path)
    agent = learned_controller(path, horizon=3)
    assert agent.name == "saved"
    assert agent.transition_record == {"kind": "saved", "form": "direct", "seed": None}
    # it plans with the saved network: the same transition as the one it was saved from
    s, u = np.array([[-0.5, 0.01]]), np.array([[0.3]])
    planned = agent.planner.transitions[0].function
    assert np.array_equal(planned(s, u), g(s, u))
