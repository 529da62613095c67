"""The vessel: its checked parameters, the one CasADi model of both fidelities, its integrators.

Data flows up from here: configs -> :func:`load_params` -> :func:`build_model` -> every
consumer. Nothing in this layer knows of simulators, controllers or campaigns.
"""
from kbctrl.model.dynamics import (
                                   FIDELITIES,
                                   INPUT_NAMES,
                                   INPUT_UNITS,
                                   NC,
                                   NO_TERMS,
                                   NP,
                                   NU,
                                   NX,
                                   P_FIELDS,
                                   STATE_NAMES,
                                   STATE_UNITS,
                                   TERM_NAMES,
                                   CoupledTerms,
                                   Model,
                                   Tables,
                                   build_model,
                                   model_for,
                                   param_vector,
                                   power_function,
                                   tables_of,
)
from kbctrl.model.fin import alpha_from_theta_end, alpha_max, coupling_excess, ray_positions, theta_end_from_alpha
from kbctrl.model.integrators import rk4, rk4_step, step_chain
from kbctrl.model.params import DEFAULT_CONFIG, CoefficientTable, VesselParams, load_params, params_from_dict

__all__ = ["FIDELITIES", "INPUT_NAMES", "INPUT_UNITS", "NC", "NO_TERMS", "NP", "NU", "NX", "P_FIELDS", "STATE_NAMES",
           "STATE_UNITS", "TERM_NAMES", "CoupledTerms", "Model", "Tables", "build_model", "model_for", "param_vector",
           "power_function", "tables_of", "alpha_from_theta_end", "alpha_max", "coupling_excess", "ray_positions",
           "theta_end_from_alpha", "rk4", "rk4_step", "step_chain", "DEFAULT_CONFIG", "CoefficientTable",
           "VesselParams", "load_params", "params_from_dict"]
