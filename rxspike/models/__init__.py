"""Dynamical models used by the examples and the agent (pure numpy functions)."""
