"""The plant side of a rollout: Eq. 6 dynamics, disturbances d1..d6 and parameter variations,
the reference trajectories (:mod:`jaxquad.plant.references`) and Eq. 10, the scenario
pytree, seeded disturbance families, RK4."""

from jaxquad.plant.disturbance import gust_signal
from jaxquad.plant.dynamics import (
    N_STATE,
    PlantParams,
    accelerations,
    hover_thrust,
    rotor_inputs,
    rotor_speeds_squared,
    state_derivative,
    translational_inputs,
)
from jaxquad.plant.family import DisturbanceFamily, check_family, sample_scenario
from jaxquad.plant.integrate import open_loop, plant_step, plant_step_offset, rk4_step
from jaxquad.plant.scenario import Scenario, cast, paper_scenario, plant_rhs

__all__ = [
    "N_STATE",
    "DisturbanceFamily",
    "PlantParams",
    "Scenario",
    "accelerations",
    "cast",
    "check_family",
    "gust_signal",
    "hover_thrust",
    "open_loop",
    "paper_scenario",
    "plant_rhs",
    "plant_step",
    "plant_step_offset",
    "rk4_step",
    "rotor_inputs",
    "rotor_speeds_squared",
    "sample_scenario",
    "state_derivative",
    "translational_inputs",
]
