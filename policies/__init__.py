"""The paper's two-level MDP (per-UAV bidding, central assignment), its factored solver and artifacts.

This package knows nothing of MAVLink.
"""
