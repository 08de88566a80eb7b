"""Preference learning (SPEC §7): Bayesian Bradley-Terry utility net and Algorithm 2.

Three layers, BoTorch style: the model gives the posterior of f at W
(:class:`UtilityNet`, :mod:`preference.model`), the query criterion scores candidates
(UCB, :mod:`preference.acquisition`), the selector builds the queries
(:mod:`preference.selection`); :class:`PreferenceOptimizer` runs Algorithm 2 with them.
Every w in and out is a numpy array of the 7 values in physical units (SPEC §1 order).

This package is the library the study server uses. The judges of trajectory pairs (the SPEC §8
metric oracle, synthetic participants), the oracle experiment of Fig. 5 and its comparisons
(random search, BoTorch's PairwiseGP) are experiments built on it: :mod:`experiments.oracle`,
:mod:`experiments.experiment`, :mod:`experiments.search`, :mod:`experiments.report`.
"""
from . import errors
from .errors import (
    ConfigError,
    InvalidParameterError,
    InvalidPreferenceError,
    NotReadyError,
    PreferenceError,
    StateError,
)
from .model import UtilityNet
from .optimizer import PreferenceConfig, PreferenceOptimizer

__all__ = [
    "PreferenceOptimizer",
    "PreferenceConfig",
    "UtilityNet",
    "errors",
    "PreferenceError",
    "InvalidParameterError",
    "InvalidPreferenceError",
    "ConfigError",
    "StateError",
    "NotReadyError",
]
