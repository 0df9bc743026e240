"""Solvers for the coordinated escort problem (they import only ``escortopt``)."""

from .cem import GaussianCEM, cem_maximise
from .dec_cem import DecCEM

__all__ = ["DecCEM", "GaussianCEM", "cem_maximise"]
