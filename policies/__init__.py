"""The paper's two-level MDP (per-UAV bidding, central assignment), its factored solver and artifacts.

This package knows nothing of MAVLink.
"""

from policies.config import Model, ModelError, load_model, model_fault_class, preset

__all__ = ["Model", "ModelError", "load_model", "model_fault_class", "preset"]
