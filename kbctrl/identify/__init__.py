"""System identification: the model's coefficients fitted to logged runs, towing and thrust-stand data.

``python -m kbctrl.identify`` (:mod:`kbctrl.identify.cli`). :func:`fit_logs` fits config
keys to logs (:func:`load_log`) and bench data (:func:`load_bench`) by multiple shooting,
with intervals and identifiability; :func:`validate_prediction` scores a model's
predictions on other logs; :func:`design_experiment` writes an input schedule that makes
the requested keys identifiable.
"""
from kbctrl.identify.design import ExperimentDesign, design_experiment
from kbctrl.identify.excitation import excitation_schedule, simulate_log
from kbctrl.identify.fit import FITTABLE, FitSettings, Identification, expected_precision, fit_logs, parse_fit_keys
from kbctrl.identify.fitted import fitted_config, write_fitted_config
from kbctrl.identify.logs import BenchData, Log, load_bench, load_log, parse_columns, write_bench
from kbctrl.identify.validate import fit_percent, validate_prediction

__all__ = ["ExperimentDesign", "design_experiment", "excitation_schedule", "simulate_log", "FITTABLE", "FitSettings",
           "Identification", "expected_precision", "fit_logs", "parse_fit_keys", "fitted_config",
           "write_fitted_config", "BenchData", "Log", "load_bench", "load_log", "parse_columns", "write_bench",
           "fit_percent", "validate_prediction"]
